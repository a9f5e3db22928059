"""The MJX 1/10-scale car (`car.xml`) and a pure step in the thesis state (9.1).

State x = [v_x, v_y, w_z, e_psi, s, e_y] (body-frame velocities of the CoG, curvilinear
pose on a `Track`), input u = [delta, a] (bicycle steering angle [rad], longitudinal
acceleration command [m/s^2]). One control period dt = 0.1 s is `n_substeps` MJX steps
(default 20 x 5 ms).

`step(car, track, x, u)` rebuilds a full MuJoCo state from x (chassis level at its rest
height, wheels rolling without slip, steering at the commanded Ackermann angles), runs the
sub-steps and reads x back: a pure function of (x, u), as controllers need. Suspension-like
states (roll, pitch, heave), tyre creep and steering-servo lag are reset each period; the
Brax environment (`racing_env.py`) keeps the whole MuJoCo state instead.

Static configuration (the MuJoCo model, sizes, addresses) lives in the frozen `Car`; only x,
u and the `Track` pytree are traced.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rollouts.envs import track as trk
from rollouts.envs._quiet import warp_notice_filtered

with warp_notice_filtered():
    import mujoco
    from mujoco import mjx

CAR_XML = Path(__file__).with_name("car.xml")
DT = 0.1  # control period [s] (Section 9.4: 10 Hz)
STEER_MAX = 0.25  # |delta| <= 0.25 rad (Section 10.4.2)
ACCEL_MIN, ACCEL_MAX = -0.7, 2.0  # a in [-0.7, 2] m/s^2 (Section 10.4.2)


@dataclasses.dataclass(frozen=True, eq=False)
class Car:
    """The loaded car: MuJoCo model, its MJX copy and the static figures derived from them."""

    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    n_substeps: int
    mass: float  # total mass [kg]
    yaw_inertia: float  # composite yaw inertia about the CoG [kg m^2]
    lf: float  # CoG to front axle [m]
    lr: float  # CoG to rear axle [m]
    half_track: float  # half the distance between left and right wheels [m]
    wheel_radius: float  # [m]
    effective_mass: float  # mass + wheel spin inertias / r^2 [kg]
    mu: float  # tyre-ground friction
    rest_z: float  # chassis height at rest on flat ground [m]
    qpos_steer: tuple[int, int]  # qpos addresses: steer_fl, steer_fr
    qpos_spin: tuple[int, int, int, int]  # spin_fl, spin_fr, spin_rl, spin_rr
    dof_steer: tuple[int, int]
    dof_spin: tuple[int, int, int, int]

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep) * self.n_substeps


def load_mj_model(timestep: float = 0.005, mu: float = 0.8,
                  xml_path: str | Path = CAR_XML) -> mujoco.MjModel:
    """The CPU MuJoCo model from `car.xml`, with the physics timestep and friction set."""
    if not (isinstance(timestep, (int, float)) and 0 < timestep <= DT):
        raise ValueError(f"timestep: expected a number in (0, {DT}], got {timestep!r}")
    if not (isinstance(mu, (int, float)) and mu > 0):
        raise ValueError(f"mu: expected a number > 0, got {mu!r}")
    m = mujoco.MjModel.from_xml_path(str(xml_path))
    m.opt.timestep = timestep
    m.geom_friction[:, 0] = mu
    return m


def load_car(n_substeps: int = 20, mu: float = 0.8, xml_path: str | Path = CAR_XML) -> Car:
    """Loads the car with dt / n_substeps physics steps per 0.1 s control period."""
    if not (isinstance(n_substeps, int) and n_substeps >= 1):
        raise ValueError(f"n_substeps: expected an int >= 1, got {n_substeps!r}")
    m = load_mj_model(DT / n_substeps, mu, xml_path)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    com = d.subtree_com[1].copy()
    yaw_inertia = 0.0
    for b in range(1, m.nbody):
        r = d.xipos[b] - com
        rot = d.ximat[b].reshape(3, 3)
        yaw_inertia += m.body_mass[b] * (r[0] ** 2 + r[1] ** 2)
        yaw_inertia += (rot @ np.diag(m.body_inertia[b]) @ rot.T)[2, 2]

    def jid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    def gid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    spins = [jid(n) for n in ("spin_fl", "spin_fr", "spin_rl", "spin_rr")]
    steers = [jid(n) for n in ("steer_fl", "steer_fr")]
    radius = float(m.geom_size[gid("wheel_rl"), 0])
    spin_inertia = sum(float(m.body_inertia[m.jnt_bodyid[j], 1] + m.dof_armature[m.jnt_dofadr[j]])
                       for j in spins)
    front = d.xpos[m.jnt_bodyid[spins[0]]] - com
    rear = d.xpos[m.jnt_bodyid[spins[2]]] - com
    # rest height: let the car settle on flat ground
    for _ in range(int(1.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    return Car(
        mj_model=m, mjx_model=mjx.put_model(m), n_substeps=n_substeps,
        mass=float(m.body_subtreemass[1]), yaw_inertia=float(yaw_inertia),
        lf=float(front[0]), lr=float(-rear[0]), half_track=float(abs(front[1])),
        wheel_radius=radius, effective_mass=float(m.body_subtreemass[1]) + spin_inertia / radius**2,
        mu=float(mu), rest_z=float(d.qpos[2]),
        qpos_steer=tuple(int(m.jnt_qposadr[j]) for j in steers),
        qpos_spin=tuple(int(m.jnt_qposadr[j]) for j in spins),
        dof_steer=tuple(int(m.jnt_dofadr[j]) for j in steers),
        dof_spin=tuple(int(m.jnt_dofadr[j]) for j in spins),
    )


def clip_input(u):
    """Projects u = [delta, a] (..., 2) onto the admissible box of Section 10.4.2."""
    return jnp.stack([jnp.clip(u[..., 0], -STEER_MAX, STEER_MAX),
                      jnp.clip(u[..., 1], ACCEL_MIN, ACCEL_MAX)], axis=-1)


def ackermann(car: Car, delta):
    """Bicycle steering angle -> (left, right) wheel angles with a common turn centre on the
    rear axle: tan(delta_lr) = L tan(delta) / (L -+ w tan(delta)), w = half track."""
    wb = car.lf + car.lr
    t = jnp.tan(delta)
    return (jnp.arctan(wb * t / (wb - car.half_track * t)),
            jnp.arctan(wb * t / (wb + car.half_track * t)))


def controls(car: Car, u):
    """u = [delta, a] (2,) -> MuJoCo ctrl (4,): two steering-servo targets and two rear-wheel
    torques tau = m_eff a r / 2 (m_eff includes the wheels' spin inertia)."""
    dl, dr = ackermann(car, u[0])
    tau = 0.5 * car.effective_mass * u[1] * car.wheel_radius
    return jnp.stack([dl, dr, tau, tau])


def _yaw_quat(psi):
    return jnp.stack([jnp.cos(psi / 2), jnp.zeros_like(psi), jnp.zeros_like(psi),
                      jnp.sin(psi / 2)])


def qpos_qvel(car: Car, track: trk.Track, x, delta):
    """MuJoCo (qpos (13,), qvel (12,)) for the thesis state x (6,) with the steering at the
    Ackermann angles of delta: level chassis at rest height, wheels rolling without slip."""
    vx, vy, wz, epsi, s, ey = (x[i] for i in range(6))
    gx, gy, psi = trk.to_global(track, s, ey, epsi)
    dl, dr = ackermann(car, delta)
    c, sn = jnp.cos(psi), jnp.sin(psi)
    root_q = jnp.concatenate([jnp.stack([gx, gy, jnp.asarray(car.rest_z, gx.dtype)]),
                              _yaw_quat(psi)])
    w, r = car.half_track, car.wheel_radius
    # wheel-centre velocities in the body frame: v + w_z x (x_w, y_w)
    vfl = (vx - wz * w, vy + wz * car.lf)
    vfr = (vx + wz * w, vy + wz * car.lf)
    spin = jnp.stack([(jnp.cos(dl) * vfl[0] + jnp.sin(dl) * vfl[1]) / r,
                      (jnp.cos(dr) * vfr[0] + jnp.sin(dr) * vfr[1]) / r,
                      (vx - wz * w) / r, (vx + wz * w) / r])
    qpos = jnp.zeros(car.mj_model.nq, gx.dtype).at[0:7].set(root_q)
    qpos = qpos.at[jnp.array(car.qpos_steer)].set(jnp.stack([dl, dr]))
    qvel = jnp.zeros(car.mj_model.nv, gx.dtype)
    qvel = qvel.at[0:3].set(jnp.stack([c * vx - sn * vy, sn * vx + c * vy, jnp.zeros_like(vx)]))
    qvel = qvel.at[5].set(wz)
    qvel = qvel.at[jnp.array(car.dof_spin)].set(spin)
    return qpos, qvel


def planar_state(qpos, qvel):
    """(X, Y, psi, v_x, v_y, w_z) of the chassis from MuJoCo qpos / qvel (free joint first:
    world-frame linear velocity, body-frame angular velocity)."""
    qw, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
    # body x and y axes in world coordinates
    ex = jnp.stack([1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy)])
    ey = jnp.stack([2 * (qx * qy - qw * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz + qw * qx)])
    v = qvel[0:3]
    psi = jnp.arctan2(ex[1], ex[0])
    return qpos[0], qpos[1], psi, ex @ v, ey @ v, qvel[5]


def thesis_state(track: trk.Track, qpos, qvel, s_prev):
    """x = [v_x, v_y, w_z, e_psi, s, e_y] from MuJoCo state; s continues s_prev (unwrapped)."""
    gx, gy, psi, vx, vy, wz = planar_state(qpos, qvel)
    s_mod, ey, epsi = trk.to_curvilinear(track, gx, gy, psi)
    s = trk.unwrap_progress(s_prev, s_mod, track.length)
    return jnp.stack([vx, vy, wz, epsi, s, ey])


def simulate_period(car: Car, data: mjx.Data, ctrl) -> mjx.Data:
    """n_substeps MJX steps with ctrl held (zero-order hold over one control period)."""
    data = data.replace(ctrl=ctrl.astype(data.ctrl.dtype))

    def sub(d, _):
        return _mjx_step(car.mjx_model, d), None

    return jax.lax.scan(sub, data, None, length=car.n_substeps)[0]


@contextlib.contextmanager
def mjx_promotion():
    """JAX's standard dtype and rank promotion around calls into MJX (and Brax's MJX
    pipeline): MJX itself promotes implicitly (mujoco-mjx 3.17: `1e-6 * (n == 0.0)` in
    math.py, a [3, 3] x [3] product in smooth.py), so a caller running with strict promotion
    (as this project's test suite does) would fail inside the third-party code. Our own code
    around it is strict-clean."""
    with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
        yield


def _mjx_step(model, data):
    with mjx_promotion():
        return mjx.step(model, data)


def template_data(car: Car) -> mjx.Data:
    """A fresh mjx.Data for the car, in the current float precision (cheap; built at trace
    time inside jitted callers, never cached across traces)."""
    return mjx.make_data(car.mjx_model)


def step(car: Car, track: trk.Track, x, u):
    """x_{t+1} = f(x_t, u_t) (9.1) through the MJX car; x: (6,), u: (2,) -> (6,).

    u is clipped to the admissible box. s in the result continues x[4] (it can exceed L).
    """
    x = jnp.asarray(x)
    u = clip_input(jnp.asarray(u, x.dtype))
    qpos, qvel = qpos_qvel(car, track, x, u[0])
    data = template_data(car).replace(qpos=qpos, qvel=qvel)
    data = simulate_period(car, data, controls(car, u))
    return thesis_state(track, data.qpos, data.qvel, x[4]).astype(x.dtype)


def make_step(car: Car):
    """A jitted `step(track, x, u)` bound to `car` (track traced: same shapes, one compile)."""
    return jax.jit(functools.partial(step, car))


def make_batched_step(car: Car):
    """A jitted step vmapped over a leading batch axis of track, x and u (B, ...)."""
    return jax.jit(jax.vmap(functools.partial(step, car)))
