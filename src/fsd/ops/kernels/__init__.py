"""Optional accelerated backends behind the signatures of fsd.ops (spconv on CUDA), torch fallback."""
