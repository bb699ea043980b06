# The paper's online mapping settings (supplementary §3.1), for priorlib-map --config:
#   priorlib-map vmap/room0 -o room0 --config workflows/paper-map.yaml
# Keys are MapperConfig's (a run's config.yaml has them all); keys left out keep their
# defaults, which are the paper's / vMAP's where the paper gives a value. Mesh resolution and
# the evaluation protocols' mesh options are flags (docs/reproduce.md says which per table).
keyframe_every: 25          # vMAP's criterion: every 25th frame (objects)
max_keyframes: 20           # buffer of 20 keyframes
steps_per_frame: 3          # 3 optimisation steps per frame
keyframes_per_step: 6       # 9600 rays among 6 keyframes per step
min_pixels: 100             # frames whose mask has >= 100 pixels
background_keyframe_every: 50   # every 50th frame for the background
fill_cavities: false        # "disable any mesh post-processing" (priorlib's default fills cavities)
seed: 0                     # --seeds N maps with seeds 0 .. N-1 (the paper: 5 runs)
model:
  box_margin: 0.1           # 10 % margin on box extents
fit:
  rays: 9600
  n_surface: 13             # 14 points per ray: 13 near the surface ...
  n_near: 1                 # ... and 1 nearer the camera
  sigma: 0.016666666666666666   # 3σ = 5 cm on Replica (ScanNet: σ = 10 cm, set fit.sigma: 0.1)
  lr_grid: 5.0e-3           # AdamW, feature grids
  lr_mlp: 3.5e-4            # AdamW, MLPs
  weight_decay: 0.1
