# The paper's mapper settings (supplementary §3; vMAP's where the paper reuses vMAP's), for
#   priorlib-map SEQ -o OUT --config workflows/paper-map.yaml [--background [--background-box ...]]
# Replica. For ScanNet use workflows/paper-map-scannet.yaml (σ = 10 cm), which extends this one.
# Keys are online.mapping.config.MapperConfig's (a run's config.yaml has them all); keys left out
# keep their defaults; any of them can be set on the command line too (--set pause.enabled=true).
# Mesh resolution and the evaluation protocols' mesh options are flags (docs/reproduce.md says
# which per table).
keyframes:
  every: 25                 # vMAP: every 25th observation of an object ...
  count: object             # ... counted per object, as vMAP (default: frames of the stream)
  max: 20                   # buffer of 20
  prune: random             # vMAP: a random keyframe goes, never the two newest (default: the oldest but the first)
  per_step: 6               # 9600 rays among 6 keyframes per step
background:
  keyframe_every: 50
  kind: vmap_mlp            # the paper "reuses vMAP's background model" (default: hashgrid)
  mlp:                      # vMAP's background parameters (its config_*_vMAP.json)
    hidden: 128             # hidden_feature_size_bg
    n_unidir_funcs: 5       # sines at 2^0 .. 2^5 of 21 axes; 2^0 .. 2^3 to the occupancy
    geometry_funcs: 3
    scale: 5.0              # bg_scale (Replica; ScanNet: 10)
    lr: 1.0e-3              # AdamW on every parameter
    weight_decay: 0.013
    iters_per_frame: 20
    rays: 1200              # n_per_optim_bg, over ...
    window: 10              # ... window_size_bg views per iteration
    n_bins_cam2surface: 5   # n_bins_cam2surface_bg
    n_bins: 9
    surface_eps: 0.1
    other_eps: 0.05         # object pixels: empty up to depth + 5 cm
steps_per_frame: 3          # 3 optimisation steps per frame
pause:
  enabled: false            # every object stepped every frame, as the paper (pausing is its future work)
lr_decay:                   # the paper's constant learning rates (default: 3x up to step 400, 0.5x from 1200)
  start: 1.0
  end: 1.0
  steps: 0
  hold: 0
min_pixels: 100             # frames whose mask has >= 100 pixels
fill_cavities: false        # "disable any mesh post-processing" (priorlib's default fills cavities)
prior_keeps_real: false     # every synthesized pixel, as the paper (default: none that carves a seen surface)
close_at_box: false         # ... nor cap surfaces at the mesh box (default: one empty layer closes them)
unseen_inside: true         # space no view saw empty is inside, meshed over the object's box + 10 % (docs/reproduce.md; default: false)
seed: 0                     # --seeds N maps with seeds 0 .. N-1 (the paper: 5 runs)
model:
  box_margin: 0.1           # 10 % margin on box extents
fit:
  rays: 9600
  n_surface: 13             # 14 points per ray: 13 near the surface ...
  n_near: 1                 # ... and 1 nearer the camera
  n_free: 14                # paper: 14 points per ray of the current views (24 only for synthesized ones)
  n_synthetic: 24
  free_space: to_depth      # vMAP's occluder rule: a mask-0 ray is empty only up to its depth + 5 cm
  free_margin: 0.05         # vMAP's other_eps
  sigma: 0.016666666666666666   # 3σ = 5 cm (Replica; ScanNet: paper-map-scannet.yaml, σ = 10 cm)
  lr_grid: 5.0e-3           # AdamW, feature grids
  lr_mlp: 3.5e-4            # AdamW, MLPs
  weight_decay: 0.1
  holdout_views: 0
