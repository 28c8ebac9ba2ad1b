import numpy as np
import pytest

from carmnav.ct import roi
from carmnav.geometry import from_rotvec
from carmnav.phantom import PhantomConfig, make_phantom
from carmnav.registration import carm_view, simulate_views


class Scene:
    """The coarse phantom (2 mm), L3 as the target, AP and lateral 128^2 views, simulated exposures (exact
    line integrals, Poisson noise, 20 % scatter blur)."""

    def __init__(self):
        self.phantom = make_phantom(0, PhantomConfig(spacing_mm=2.0))
        self.roi = roi(self.phantom.labels, "vertebrae_L3")
        self.truth = from_rotvec([0.03, -0.02, 0.04], [3.0, -5.0, 10.0])
        lab = self.phantom.labels
        ijk = np.argwhere(lab.labels == lab.id_of("vertebrae_L3"))[::3]
        self.target_ct = ijk @ lab.ct_from_voxel[:3, :3].T + lab.ct_from_voxel[:3, 3]
        self.centre_tracker = self.truth[:3, :3] @ self.target_ct.mean(axis=0) + self.truth[:3, 3]
        self.projectors = [carm_view(self.centre_tracker, lao_deg=a, size_px=(128, 128), pixel_spacing_mm=(1.6, 1.6))
                           for a in (0.0, 90.0)]
        self.xrays = simulate_views(self.phantom.volume, self.truth, self.projectors, seed=1)


@pytest.fixture(scope="session")
def scene():
    return Scene()
