"""The mesh objects the cell knows (:data:`MESHES`), by object spec (the part loading lives in cell.sim.parts)."""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

#: the duck: the mesh shipped with its V-HACD parts in pybullet_data, spawned in its own mesh frame (the
#: collision OBJ of convex parts, one ``o`` group each, the visual OBJ, the scale and the rotation
#: (x, y, z, w) that makes the mesh upright)
DUCK = {"collision_obj": "duck_vhacd.obj", "visual_obj": "duck.obj", "scale": 0.05,
         "upright": (float(np.sin(np.pi / 4)), 0.0, 0.0, float(np.cos(np.pi / 4)))}


class _Meshes(Mapping):
    """The mesh objects the cell knows, as a read-only mapping keyed by object spec.

    ``spec in MESHES`` is true for every part spec of :mod:`cell.sim.parts` (the duck, the library names of
    pybullet_data meshes such as ``teddy``, ``mug``, ``random_urdfs/000``, and paths of ``.obj``, ``.stl``
    and ``.urdf`` files, optionally with ``?scale=...&density=...``), by the spec's form; iterating
    lists the library names (with ``random_urdfs/NNN`` standing for the thousand random URDFs)."""

    def __contains__(self, spec) -> bool:
        from cell.core.part_specs import is_part_spec

        return is_part_spec(spec)

    def __getitem__(self, spec):
        if spec == "duck":
            return DUCK
        if spec in self:
            return {"spec": str(spec)}
        raise KeyError(spec)

    def __iter__(self):
        from cell.core.part_specs import library_names

        return iter(library_names())

    def __len__(self) -> int:
        from cell.core.part_specs import library_names

        return len(library_names())


#: object specs that are meshes (see :class:`_Meshes`)
MESHES = _Meshes()

