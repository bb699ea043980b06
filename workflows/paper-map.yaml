# The paper's mapper settings (supplementary §3; vMAP's where the paper reuses vMAP's), for
#   priorlib-map SEQ -o OUT --config workflows/paper-map.yaml [--background --background-box ...]
# Replica. For ScanNet use workflows/paper-map-scannet.yaml (σ = 10 cm). Keys: online.mapper.MapperConfig.
keyframe_every: 25          # vMAP: every 25th observation of an object ...
keyframe_count: object      # ... counted per object, as vMAP (default: frames of the stream)
max_keyframes: 20           # buffer of 20
keyframe_prune: random      # vMAP: a random keyframe goes, never the two newest (default: the oldest but the first)
background_keyframe_every: 50
steps_per_frame: 3
keyframes_per_step: 6
min_pixels: 100
fit:
  rays: 9600
  n_surface: 13
  n_near: 1
  sigma: 0.016666666666666666   # 3σ = 5 cm (Replica)
  lr_grid: 5.0e-3
  lr_mlp: 3.5e-4
  weight_decay: 0.1
  holdout_views: 0
