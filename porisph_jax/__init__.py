"""porisph_jax: stabilised incompressible SPH for surface and seepage flow in porous media."""

__version__ = "0.1.0"
