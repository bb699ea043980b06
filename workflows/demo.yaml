# Small and fast: `make demo` and the end-to-end tests. Same stages as the paper, smaller numbers.
name: demo
description: small and fast (make demo, tests)
render:
  backend: raycast
  views: 12
  resolution: 192
embed:
  clip_model: ViT-B-32     # a CPU-sized CLIP; pass --clip-weights PATH to embed for real
  download: false          # the demo never downloads: no weights → a library without embeddings
  optional: true           # ... which says so; online then refuses retrieval (oracle mode works)
fit:
  steps: 200
  rays: 4096
