"""The held-out scene family: overhead depth frames built by code that shares nothing with the
training generator (`barrierless.learning`), for evaluation only.

Never used for training, tuning or model selection. Its people are single triangle meshes lofted
from stacked superelliptic cross-sections by this package's own code (`meshes`, `bodies`), its
Kinect-like depth errors are its own implementation (`noise`: disparity-domain noise correlated
in blocks, projector shadows beside depth steps, slant dropouts, a ragged border), its clutter
is its own (traffic cones, pallets, carts, shelves), and its scenes are drawn by its own sampler
(`frames`). `bodies.operator_bodies` draws the cell's operators with these bodies in the closed
loop (``make_station(..., operator_bodies=...)``). ``tests/test_heldout.py`` checks that
importing it loads no module of `barrierless.learning`.
"""
