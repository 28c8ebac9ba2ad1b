"""The built-in synthetic lumbar spine phantom (L1-L5, discs, 11 skin fiducials) that the demo and tests use."""

from carmnav.phantom._spine import LABEL_NAMES, Phantom, PhantomConfig, make_phantom

__all__ = ["LABEL_NAMES", "Phantom", "PhantomConfig", "make_phantom"]
