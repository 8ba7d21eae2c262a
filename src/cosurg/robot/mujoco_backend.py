"""MuJoCo backend: the PSM built in code from the DH table, position-controlled.

Imported only by ``make_robot("mujoco")``. The model is generated with
``mujoco.MjSpec`` from :mod:`cosurg.robot.psm` (one body per DH link, primitive
geometry only, no meshes). Each joint has a position actuator (stiffness kp)
and a velocity actuator (damping kv) fed the setpoint velocity, i.e. a PD loop
with velocity feed-forward; the gains put every joint at a natural frequency of
25 Hz, critically damped, on an effective inertia dominated by the joint
armature (reflected motor inertia). Within one ``step(dt)`` the setpoint is
interpolated from where it was to the goal over the physics sub-steps (then
rate limited), so the arm moves smoothly between 10 ms servo commands.

Gravity is disabled: the dVRK's PSM is gravity-balanced mechanically and its
PID loop holds the joints, so the tracking we model is the servo's, not a sag.
Contacts are disabled (the task has no obstacles). The jaw is two hinged
fingers opening symmetrically about the wrist-yaw axis.

``measured_cp`` is MuJoCo's own tip-site pose, so the conformance check's
"measured_cp = FK(measured_js)" independently checks the model against
:mod:`cosurg.robot.psm`.
"""

from __future__ import annotations

import math
import os
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from cosurg.errors import RobotError
from cosurg.robot.base import FloatArray, RobotBackend
from cosurg.robot.psm import (
    _A_LINKS,
    _DH_D,
    _DH_OFFSET,
    _PRISMATIC,
    _T_6_TIP,
    JOINT_NAMES,
    N_JOINTS,
    PSMKinematics,
)

#: Natural frequency [rad/s] and damping ratio of every joint servo.
SERVO_OMEGA = 2 * math.pi * 25.0
SERVO_ZETA = 1.0
# Armature per joint [kg m^2, or kg for the insertion], then the jaw fingers.
_ARMATURE = (0.05, 0.05, 0.5, 1e-3, 1e-3, 1e-3)
_JAW_ARMATURE = 1e-4


def _pos_quat(T: FloatArray) -> tuple[list[float], list[float]]:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
    return T[:3, 3].tolist(), quat.tolist()


def build_spec(kinematics: PSMKinematics, timestep_s: float) -> mujoco.MjSpec:
    """The PSM as an MjSpec: bodies from the modified DH table, primitive geoms."""
    spec = mujoco.MjSpec()
    spec.modelname = "dvrk_psm_lnd"
    spec.compiler.degree = False  # joint ranges in radians
    spec.option.timestep = timestep_s
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    lo, hi = kinematics.joint_limits
    grey, steel, dark = [0.6, 0.6, 0.65, 1.0], [0.8, 0.8, 0.85, 1.0], [0.2, 0.2, 0.25, 1.0]

    def geom(
        body: mujoco.MjsBody,
        kind: mujoco.mjtGeom,
        size: list[float],
        rgba: list[float],
        density: float,
        **kw: object,
    ) -> None:
        g = body.add_geom(type=kind, size=size, rgba=rgba, density=density, **kw)
        g.contype = 0
        g.conaffinity = 0

    spec.worldbody.add_light(pos=[0.0, -0.3, 0.5], dir=[0.0, 0.5, -1.0])
    geom(spec.worldbody, mujoco.mjtGeom.mjGEOM_SPHERE, [0.003, 0, 0], [1, 0.3, 0.2, 1], 0.0)
    geom(
        spec.worldbody,
        mujoco.mjtGeom.mjGEOM_PLANE,
        [0.3, 0.3, 0.01],
        [0.3, 0.35, 0.4, 1],
        0.0,
        pos=[0.0, 0.0, -0.2],
    )
    spec.worldbody.add_camera(name="front", pos=[0.0, -0.7, 0.1], xyaxes=[1, 0, 0, 0, 0.2, 1])
    parent = spec.worldbody
    for i in range(N_JOINTS):
        fixed = _A_LINKS[i].copy()
        if _PRISMATIC[i]:
            fixed = fixed @ _tz(_DH_OFFSET[i])
        else:
            fixed = fixed @ _tz(_DH_D[i]) @ _rz(_DH_OFFSET[i])
        pos, quat = _pos_quat(fixed)
        body = parent.add_body(name=f"link{i + 1}", pos=pos, quat=quat)
        body.add_joint(
            name=JOINT_NAMES[i],
            axis=[0.0, 0.0, 1.0],
            range=[lo[i], hi[i]],
            type=mujoco.mjtJoint.mjJNT_SLIDE if _PRISMATIC[i] else mujoco.mjtJoint.mjJNT_HINGE,
            armature=_ARMATURE[i],
        )
        parent = body
        cap, box = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX
        if i == 0:  # outer yaw: the arm's base casting, along the yaw axis
            geom(
                body,
                mujoco.mjtGeom.mjGEOM_CYLINDER,
                [0.015, 0.05, 0],
                dark,
                100.0,
                pos=[0.0, 0.0, 0.35],
            )
        elif i == 1:  # outer pitch: the rail the carriage slides on, outside the body
            geom(body, cap, [0.01, 0, 0], grey, 100.0, fromto=[0.0, 0.2, 0.02, 0.0, 0.45, 0.02])
        elif i == 2:  # insertion carriage, at the back end of the instrument
            geom(body, box, [0.015, 0.015, 0.02], dark, 100.0, pos=[0.0, 0.0, -0.02])
        elif i == 3:  # instrument shaft, 8.4 mm diameter, ending at the wrist
            geom(
                body,
                cap,
                [0.0042, 0, 0],
                steel,
                1000.0,
                fromto=[0.0, 0.0, -_DH_D[3], 0.0, 0.0, 0.0],
            )
        elif i == 4:  # wrist link from the pitch axis to the yaw axis
            geom(
                body,
                cap,
                [0.0025, 0, 0],
                grey,
                1000.0,
                fromto=[0.0, 0.0, 0.0, float(_A_LINKS[5][0, 3]), 0.0, 0.0],
            )
        else:  # wrist-yaw clevis, the tip site and two jaw fingers
            geom(body, mujoco.mjtGeom.mjGEOM_SPHERE, [0.0025, 0, 0], grey, 1000.0)
            pos_tip, quat_tip = _pos_quat(_T_6_TIP)
            body.add_site(name="tip", pos=pos_tip, quat=quat_tip, size=[0.001, 0, 0])
            tip_len = float(np.linalg.norm(_T_6_TIP[:3, 3]))
            for side in ("a", "b"):
                finger = body.add_body(name=f"jaw_{side}")
                finger.add_joint(
                    name=f"jaw_{side}",
                    axis=[0.0, 0.0, 1.0],
                    range=[-1.6, 1.6],
                    armature=_JAW_ARMATURE,
                )
                geom(
                    finger,
                    box,
                    [0.001, tip_len / 2, 0.0015],
                    steel,
                    1000.0,
                    pos=[0.0, tip_len / 2, 0.0015 if side == "a" else -0.0015],
                )
    for name in (*JOINT_NAMES, "jaw_a", "jaw_b"):
        arm = _JAW_ARMATURE if name.startswith("jaw") else _ARMATURE[JOINT_NAMES.index(name)]
        kp = arm * SERVO_OMEGA**2
        kv = 2.0 * SERVO_ZETA * arm * SERVO_OMEGA
        pa = spec.add_actuator(name=f"{name}_pos", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        pa.set_to_position(kp=kp)
        va = spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        va.set_to_velocity(kv=kv)
    return spec


def _tz(d: float) -> FloatArray:
    t = np.eye(4)
    t[2, 3] = d
    return t


def _rz(theta: float) -> FloatArray:
    t = np.eye(4)
    c, s = math.cos(theta), math.sin(theta)
    t[:2, :2] = ((c, -s), (s, c))
    return t


class MujocoPSM(RobotBackend):
    """PSM simulated in MuJoCo.

    Args:
        kinematics: the arm model; default Classic PSM + Large Needle Driver.
        q0: (6,) initial joints, default home.
        timestep_s: physics step, at most 1 ms (1 kHz); default 1 ms.
    """

    name = "mujoco"

    def __init__(
        self,
        kinematics: PSMKinematics | None = None,
        q0: ArrayLike | None = None,
        timestep_s: float = 1e-3,
    ) -> None:
        if not (0.0 < timestep_s <= 1e-3):
            raise RobotError(f"timestep_s: expected in (0, 0.001] s, got {timestep_s}")
        super().__init__(kinematics, q0)
        self.spec = build_spec(self.kinematics, timestep_s)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.timestep_s = float(self.model.opt.timestep)
        self._site = self.model.site("tip").id
        self._qpos = self.data.qpos[:N_JOINTS]
        self._ctrl_pos = self.data.ctrl[0:16:2]  # (8,) position targets
        self._ctrl_vel = self.data.ctrl[1:16:2]  # (8,) velocity feed-forward
        self._sp_start = np.empty(N_JOINTS)
        self._goal_end = np.empty(N_JOINTS)
        self._gl: Any = None
        self._mjr: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._teleport(self._setpoint, 0.0)

    def _advance(self, dt: float) -> float:
        n = round(dt / self.timestep_s)
        if n < 1:
            raise RobotError(
                f"step: dt = {dt} s is shorter than the physics step {self.timestep_s} s"
            )
        ts = self.timestep_s
        self._sp_start[:] = self._setpoint
        self._goal_end[:] = self._goal
        for k in range(1, n + 1):
            # Interpolate the goal over the step, then rate limit (base class).
            self._goal[:] = self._sp_start + (k / n) * (self._goal_end - self._sp_start)
            vel = self._update_setpoint(ts)
            self._ctrl_pos[:N_JOINTS] = self._setpoint
            self._ctrl_vel[:N_JOINTS] = vel
            half = 0.5 * self._jaw_setpoint
            self._ctrl_pos[N_JOINTS:] = (half, -half)
            mujoco.mj_step(self.model, self.data)
        self._goal[:] = self._goal_end
        mujoco.mj_kinematics(self.model, self.data)  # poses at the new qpos
        return n * ts

    def _read_q(self) -> FloatArray:
        return self._qpos

    def _read_jaw(self) -> float:
        return float(self.data.qpos[N_JOINTS] - self.data.qpos[N_JOINTS + 1])

    def _teleport(self, q: FloatArray, jaw: float) -> None:
        self.data.qpos[:N_JOINTS] = q
        self.data.qpos[N_JOINTS:] = (0.5 * jaw, -0.5 * jaw)
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = 0.0
        self._ctrl_pos[:N_JOINTS] = q
        self._ctrl_pos[N_JOINTS:] = (0.5 * jaw, -0.5 * jaw)
        mujoco.mj_forward(self.model, self.data)

    def measured_cp(self) -> FloatArray:
        """(4, 4) tip pose from MuJoCo's own tip site [m]."""
        self._check_open()
        out = np.eye(4)
        out[:3, :3] = self.data.site_xmat[self._site].reshape(3, 3)
        out[:3, 3] = self.data.site_xpos[self._site]
        return out

    def render(self, width: int = 640, height: int = 480, camera: str = "front") -> np.ndarray:
        """Render the arm offscreen.

        Tries EGL, then OSMesa (or only the one named by ``MUJOCO_GL``).

        Returns:
            (height, width, 3) uint8 RGB image.

        Raises:
            RobotError: no offscreen OpenGL renderer is available, or bad size.
        """
        self._check_open()
        if not (0 < width <= 1280 and 0 < height <= 960):
            raise RobotError(
                f"render: width, height must be in 1..1280, 1..960, got {width}, {height}"
            )
        if self._mjr is None:
            self._open_gl()
        assert self._mjr is not None and self._scene is not None
        self._gl.make_current()
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = self.model.camera(camera).id
        mujoco.mjv_updateScene(
            self.model,
            self.data,
            mujoco.MjvOption(),
            None,
            cam,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, self._scene, self._mjr)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, rect, self._mjr)
        return np.flipud(rgb).copy()

    def _open_gl(self) -> None:
        wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
        choices = (wanted,) if wanted in ("egl", "osmesa") else ("egl", "osmesa")
        errors = []
        for backend in choices:
            try:
                if backend == "egl":
                    from mujoco.egl import GLContext
                else:
                    from mujoco.osmesa import GLContext  # type: ignore[no-redef]
                gl = GLContext(1280, 960)
                gl.make_current()
                self._mjr = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
            except Exception as err:  # noqa: BLE001 - any failure means "not available"
                errors.append(f"{backend}: {type(err).__name__}: {err}")
                continue
            self._gl = gl
            self._scene = mujoco.MjvScene(self.model, maxgeom=200)
            return
        raise RobotError(
            "mujoco render: no offscreen OpenGL renderer is available ("
            + "; ".join(errors)
            + "). Install EGL (libegl1 + a GPU driver or "
            "Mesa) or OSMesa (libosmesa6), or set MUJOCO_GL=egl|osmesa."
        )

    def _close(self) -> None:
        self._mjr = None
        self._scene = None
        if self._gl is not None:
            try:
                self._gl.free()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
            self._gl = None
