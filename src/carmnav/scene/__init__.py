"""The virtual scene: the operating room around the C-arm as plain data, and a viser web front end.

:class:`SceneModel` holds parts (closed triangle meshes, mm) fixed in named frames (``tracker``, ``ct``,
``carm/<link>``, ``ghost/<link>``, ``hand/<i>``) and the state that poses them (joints q in mm and rad, the
planned ghost, the hands); :meth:`SceneModel.frames` gives every ``tracker_from_<frame>`` by forward kinematics.
Nothing here imports a renderer: :func:`serve` (viser, imported on call) and :func:`snapshot_figure` (matplotlib)
are two front ends of the same model. See docs/scene.md.
"""

from carmnav.scene._build import BONE_HU, SKIN_HU, load_session, scene_from_ct
from carmnav.scene._carm import CARM_COLORS, carm_parts
from carmnav.scene._model import COLORS, LINK_FRAMES, SCENE_VIEWS, Part, PointCloud, SceneModel
from carmnav.scene._shapes import decimate, mesh_volume
from carmnav.scene._snapshot import snapshot_figure

__all__ = [
    "BONE_HU",
    "CARM_COLORS",
    "COLORS",
    "LINK_FRAMES",
    "SCENE_VIEWS",
    "SKIN_HU",
    "Part",
    "PointCloud",
    "SceneModel",
    "carm_parts",
    "decimate",
    "load_session",
    "mesh_volume",
    "scene_from_ct",
    "serve",
    "snapshot_figure",
]


def serve(model, port: int = 8080, host: str = "127.0.0.1", **kwargs):
    """Serve ``model`` in the browser with viser (:class:`carmnav.scene._viser.SceneServer`); returns the running
    server (``.url``, ``.stop()``). Raises :class:`carmnav.errors.InputError` when the port is in use, naming the
    next free one."""
    from carmnav.scene._viser import SceneServer

    return SceneServer(model, port=port, host=host, **kwargs)
