"""Static configuration of the racing LMPC (Table 9.1 defaults)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RacingConfig:
    """Controller parameters (hashable: a jit static argument).

    Table 9.1: l = j - 2 (`num_iterations` = 2 stored iterations in the safe set), K = 20,
    D = diag(0,0,0,0,1,0) (`safe_set_weight`), Q = diag(0.1,1,1,0,0,0) (`sysid_weight`),
    P = 80 (`num_neighbours`), h = 10 (`bandwidth`), N = 12 (`horizon`).

    Beyond the table (Section 9.4 mentions the input-rate cost; the rest follows the public
    racing code): `input_rate_weight` dR on (delta, a) increments, a soft terminal constraint
    x_N = D lambda + sigma with quadratic weight `terminal_slack_weight` (per state), soft lane
    constraints |e_y| <= half_width - `lane_margin` + sigma_k with quadratic/linear weights
    `lane_slack_quadratic` / `lane_slack_linear`, and `ridge` regularising the regression;
    `midpoint_curvature` evaluates kappa in (9.12) at s + v_x dt / 2 (the thesis: at s) when
    `kinematic_substeps` = 1; with `kinematic_substeps` > 1 (default 10) (9.12) is integrated
    with that many Euler sub-steps, kappa(s) looked up at each (as the plants do).
    `trust_region_weight` W on (v_x, v_y, w_z): the cost sum_{k=1}^{N-1} ||x_k - x_bar_k||^2_W
    keeps the plan near the linearisation trajectory, where the ATV model was identified.
    The terminal-slack weights are large (an almost hard (9.8c)).
    `lateral_accel_max` > 0 [m/s^2] adds the soft constraint |v_x w_z| <= a_max + sigma_k on
    the predicted states k = 1..N, linearised around the linearisation trajectory (x_bar_k,
    z_t for k = N), slack weights `lateral_accel_slack_quadratic` / `_linear` (not in the
    thesis; 0 = off, the QP is then exactly the one without it).
    """

    horizon: int = 12
    num_safe_points: int = 20
    num_iterations: int = 2
    safe_set_weight: tuple = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    num_neighbours: int = 80
    bandwidth: float = 10.0
    sysid_weight: tuple = (0.1, 1.0, 1.0, 0.0, 0.0, 0.0)
    ridge: float = 1e-6
    dt: float = 0.1
    steer_max: float = 0.25
    accel_min: float = -0.7
    accel_max: float = 2.0
    input_rate_weight: tuple = (1.0, 0.1)
    terminal_slack_weight: tuple = (5e5, 5e4, 5e4, 5e4, 5e5, 5e4)
    lane_margin: float = 0.10
    lane_slack_quadratic: float = 1000.0
    lane_slack_linear: float = 100.0
    midpoint_curvature: bool = True
    kinematic_substeps: int = 10
    trust_region_weight: tuple = (10.0, 10.0, 1.0)
    lateral_accel_max: float = 0.0
    lateral_accel_slack_quadratic: float = 100.0
    lateral_accel_slack_linear: float = 10.0

    def __post_init__(self):
        for name in ("horizon", "num_safe_points", "num_iterations", "num_neighbours",
                     "kinematic_substeps"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"RacingConfig: argument {name!r} must be a positive int, "
                                 f"got {v!r}")
        for name, size in (("safe_set_weight", 6), ("sysid_weight", 6),
                           ("input_rate_weight", 2), ("terminal_slack_weight", 6),
                           ("trust_region_weight", 3)):
            v = getattr(self, name)
            if len(v) != size or any(float(w) < 0 for w in v):
                raise ValueError(f"RacingConfig: argument {name!r} must be {size} non-negative "
                                 f"numbers, got {v!r}")
        for name in ("bandwidth", "dt"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"RacingConfig: argument {name!r} must be > 0, "
                                 f"got {getattr(self, name)!r}")
        if not self.accel_min < self.accel_max or not self.steer_max > 0:
            raise ValueError("RacingConfig: arguments 'accel_min' < 'accel_max' and "
                             "'steer_max' > 0 required")
        if self.lateral_accel_max < 0:
            raise ValueError("RacingConfig: argument 'lateral_accel_max' must be >= 0")
        if self.ridge < 0 or self.lane_margin < 0:
            raise ValueError("RacingConfig: arguments 'ridge' and 'lane_margin' must be >= 0")
