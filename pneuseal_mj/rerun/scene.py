"""The MuJoCo scene in Rerun: the shapes of an ``MjModel``'s geoms, its bodies' poses per sample.

Entity tree under a prefix (on the "sim" timeline):

    world/<body>                      body pose (translation, xyzw quaternion) per sample
    world/<body>/<geom>               static shape in the body frame

The geoms of the body carrying a unit's slide joint (its piston) are coloured by the chamber
pressure difference p1 - p2: red when the front chamber pushes harder, blue when the back one
does, grey when balanced (full colour at |p1 - p2| = ambient pressure). Poses come from the run
(``SimulationResult.xpos``/``xquat``) or, for a run that did not record them, from its piston
positions and hinge angles (``body_poses``). Used by ``rerun.log`` (one run) and
``rerun.compare`` (several runs, one scene each).
"""

import re

import mujoco
import numpy as np
import rerun as rr

from ..errors import ParameterError

_G = mujoco.mjtGeom
_SOLID = rr.components.FillMode.Solid
_FALLBACK_PLANE_HALF_M = 1.0  # MuJoCo size 0 means an infinite plane; draw a finite patch
_PLANE_HALF_THICKNESS_M = 1e-3


def _xyzw(q_wxyz):
    q = np.asarray(q_wxyz, dtype=np.float64)
    return q[..., [1, 2, 3, 0]]


def _rgba8(rgba):
    return (np.clip(np.asarray(rgba, dtype=np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def pressure_colors(p1_pa, p2_pa, ambient_pa):
    """(n, 4) uint8 RGBA from the chamber pressure difference (see module docstring)."""
    s = np.clip((np.asarray(p1_pa) - np.asarray(p2_pa)) / ambient_pa, -1.0, 1.0)[:, None]
    grey, red, blue = (
        np.array([200.0, 200.0, 200.0]),
        np.array([220.0, 40.0, 30.0]),
        np.array([30.0, 80.0, 230.0]),
    )
    rgb = np.where(s >= 0, grey + s * (red - grey), grey - s * (blue - grey))
    out = np.empty((len(s), 4), dtype=np.uint8)
    out[:, :3] = (rgb + 0.5).astype(np.uint8)
    out[:, 3] = 255
    return out


def geom_archetype(m, g, with_color=True):
    """The Rerun archetype drawing geom ``g`` in its own frame, or None for types not drawn
    (height fields, SDFs). MuJoCo capsules and cylinders run along the geom's z axis."""
    t, size = int(m.geom_type[g]), m.geom_size[g]
    rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
    color = {"colors": [_rgba8(rgba)]} if with_color else {}
    if t == _G.mjGEOM_BOX:
        return rr.Boxes3D, dict(half_sizes=[size], fill_mode=_SOLID, **color)
    if t == _G.mjGEOM_SPHERE:
        return rr.Ellipsoids3D, dict(half_sizes=[[size[0]] * 3], fill_mode=_SOLID, **color)
    if t == _G.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D, dict(half_sizes=[size], fill_mode=_SOLID, **color)
    if t == _G.mjGEOM_CAPSULE:
        # Rerun's capsule runs from its origin to +z * length; MuJoCo's is centred.
        return rr.Capsules3D, dict(
            lengths=[2 * size[1]],
            radii=[size[0]],
            translations=[[0.0, 0.0, -size[1]]],
            fill_mode=_SOLID,
            **color,
        )
    if t == _G.mjGEOM_CYLINDER:
        return rr.Cylinders3D, dict(
            lengths=[2 * size[1]], radii=[size[0]], fill_mode=_SOLID, **color
        )
    if t == _G.mjGEOM_PLANE:
        half = [
            size[0] or _FALLBACK_PLANE_HALF_M,
            size[1] or _FALLBACK_PLANE_HALF_M,
            _PLANE_HALF_THICKNESS_M,
        ]
        return rr.Boxes3D, dict(
            half_sizes=[half],
            centers=[[0.0, 0.0, -_PLANE_HALF_THICKNESS_M]],
            fill_mode=_SOLID,
            **color,
        )
    if t == _G.mjGEOM_MESH:
        mid = int(m.geom_dataid[g])
        va, vn = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        fa, fn = int(m.mesh_faceadr[mid]), int(m.mesh_facenum[mid])
        return rr.Mesh3D, dict(
            vertex_positions=m.mesh_vert[va : va + vn],
            triangle_indices=m.mesh_face[fa : fa + fn],
            **({"albedo_factor": _rgba8(rgba)} if with_color else {}),
        )
    return None


def path_part(name, fallback):
    """An entity-path part: letters, digits, '_' and '-' only (no escaping needed)."""
    s = re.sub(r"[^A-Za-z0-9_-]+", "_", name or "").strip("_")
    return s or fallback


def unique_parts(names):
    """``names`` with repeats numbered (``a``, ``a_1``, ...), so each names one entity."""
    seen, out = {}, []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}_{k}")
    return out


class Scene:
    """The MuJoCo scene of one model in a recording, under ``prefix`` ("" for a single run,
    ``runs/<label>/`` in a comparison): ``world`` holds one entity per body with a drawn geom
    and one per geom (its shape, static, in the body frame). ``log_static`` writes the shapes;
    ``send`` the body poses and piston colours of a slice of a result."""

    def __init__(self, pmodel, prefix=""):
        m = pmodel.model
        self.pmodel = pmodel
        self.world = f"{prefix}world"
        body_names = unique_parts(
            [
                path_part(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b), f"body{b}")
                for b in range(m.nbody)
            ]
        )
        body_entity = [f"{self.world}/{n}" for n in body_names]
        self.geoms = []  # (geom id, entity path, archetype class, kwargs)
        geom_names = {}
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            drawn = geom_archetype(m, g)
            if drawn is None:
                continue
            name = path_part(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g), f"geom{g}")
            k = geom_names.setdefault((b, name), 0)
            geom_names[(b, name)] = k + 1
            self.geoms.append((g, f"{body_entity[b]}/{name if k == 0 else f'{name}_{k}'}", *drawn))
        with_geoms = sorted({int(m.geom_bodyid[g]) for g, *_ in self.geoms})
        self.body_paths = [(b, body_entity[b]) for b in with_geoms if b != 0]
        # A unit's piston is the body its slide joint moves.
        slide_body = {
            i: int(m.jnt_bodyid[np.flatnonzero(m.jnt_qposadr == u.slide_qpos)[0]])
            for i, u in enumerate(pmodel.units)
        }
        self.ambient_pa = [u.params.ambient_pressure_pa for u in pmodel.units]
        self.piston_geoms = [
            (i, path, arch)
            for i in slide_body
            for g, path, arch, _ in self.geoms
            if int(m.geom_bodyid[g]) == slide_body[i] and arch is not rr.Mesh3D
        ]

    def check(self, result):
        """Refuse a result whose recorded poses are of another model (``ParameterError``)."""
        nbody = self.pmodel.model.nbody
        if result.xpos is not None and result.xpos.shape[1] != nbody:
            raise ParameterError(
                f"Rerun model has {nbody} bodies, the run records {result.xpos.shape[1]}"
            )

    def log_static(self, rec, result):
        """The shapes; and, when the result has no body poses (e.g. the numpy plant), the
        scene at the model's qpos0."""
        m = self.pmodel.model
        rec.log(self.world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        pistons = {p for _, p, _ in self.piston_geoms}
        for g, path, archetype, kwargs in self.geoms:
            rec.log(
                path,
                rr.Transform3D(translation=m.geom_pos[g], quaternion=_xyzw(m.geom_quat[g])),
                static=True,
            )
            if path in pistons:
                kwargs = {
                    k: v for k, v in kwargs.items() if k != "colors"
                }  # colours are per sample
            rec.log(path, archetype(**kwargs), static=True)
        if result.xpos is None:
            d = mujoco.MjData(m)
            mujoco.mj_kinematics(m, d)
            for b, path in self.body_paths:
                rec.log(
                    path,
                    rr.Transform3D(translation=d.xpos[b], quaternion=_xyzw(d.xquat[b])),
                    static=True,
                )

    def send(self, rec, index, result, sl):
        """Rows ``sl`` of the result at the time ``index``: body poses and piston colours, one
        send_columns call per entity."""
        send = rec.send_columns
        if result.xpos is not None:
            for b, path in self.body_paths:
                send(
                    path,
                    index,
                    rr.Transform3D.columns(
                        translation=result.xpos[sl, b], quaternion=_xyzw(result.xquat[sl, b])
                    ),
                )
        for i, path, archetype in self.piston_geoms:
            colors = pressure_colors(
                result.series["p1"][sl, i], result.series["p2"][sl, i], self.ambient_pa[i]
            )
            send(path, index, archetype.columns(colors=colors))


def body_poses(pmodel, result):
    """Body positions (n, nbody, 3) and wxyz quaternions (n, nbody, 4) from the recorded piston
    positions and hinge angles, or None when the model has joints besides the units' slides
    and hinges (their positions are not in a result)."""
    m = pmodel.model
    slide, _, hinge, _, _ = pmodel.index_arrays()
    if sorted(np.r_[slide, hinge].tolist()) != list(range(m.nq)):
        return None
    d = mujoco.MjData(m)
    n = result.n_samples
    xpos, xquat = np.empty((n, m.nbody, 3)), np.empty((n, m.nbody, 4))
    x, theta = result.series["x"], result.series["theta"]
    for k in range(n):
        d.qpos[slide] = x[k]
        d.qpos[hinge] = theta[k]
        mujoco.mj_kinematics(m, d)
        xpos[k], xquat[k] = d.xpos, d.xquat
    return xpos, xquat
