# Small and fast: `make demo` and the end-to-end tests. Same stages as the paper, smaller numbers.
name: demo
description: small and fast (make demo, tests)
render:
  backend: raycast
  views: 12
  resolution: 192
