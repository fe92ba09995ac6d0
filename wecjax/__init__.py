"""wecjax: a differentiable, vectorised JAX simulator of a heaving-buoy wave energy converter
with a compressible hydraulic power take-off, for piston-ring and cylinder-bore wear."""
