"""Tracks: geometry of the Chapter 9 tracks, frame conversions, lap counting, input errors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rollouts.envs import track as trk


@pytest.fixture(params=["oval", "l_shape"])
def track(request):
    return trk.get_track(request.param)


def test_lengths_match_the_public_racing_code():
    # segment lengths summed in the code; the issue states 19.23 m for the L-shape
    assert float(trk.oval().length) == pytest.approx(13.0, abs=1e-12)
    assert float(trk.l_shape().length) == pytest.approx(19.23, abs=5e-3)
    assert float(trk.l_shape().half_width) == 0.4


def test_centreline_is_continuous_and_closed(track):
    eps = 1e-7
    for s0 in np.asarray(track.seg_s0)[1:]:
        a = np.array(trk.centerline(track, s0 - eps))
        b = np.array(trk.centerline(track, s0 + eps))
        assert np.allclose(a, b, atol=1e-5)
    start = np.array(trk.centerline(track, 0.0))
    end = np.array(trk.centerline(track, float(track.length) - 1e-9))
    assert np.allclose(start[:2], end[:2], atol=1e-6)
    assert abs(float(trk.wrap_angle(end[2] - start[2]))) < 1e-6


def test_curvature_is_piecewise_constant_with_signed_arcs():
    k = math.pi / 4.5
    o = trk.oval()
    assert float(trk.curvature(o, 0.5)) == 0.0
    assert float(trk.curvature(o, 3.0)) == pytest.approx(k)
    assert float(trk.curvature(o, 13.0 + 3.0)) == pytest.approx(k)  # s modulo L
    lsh = trk.l_shape()
    assert float(trk.curvature(lsh, 1.0 + 4.5 + 1.0)) == pytest.approx(-k)  # the right arc


def test_heading_integrates_curvature(track):
    # psi(s) - psi(0) = integral of kappa: a numerical check of the arc geometry
    s = jnp.linspace(0.0, float(track.length) - 1e-9, 20001)
    x, y, psi = jax.jit(trk.centerline)(track, s)
    dpsi = np.diff(np.unwrap(np.asarray(psi)))
    kap = np.asarray(trk.curvature(track, s[:-1]))
    same = kap == np.asarray(trk.curvature(track, s[1:]))  # intervals inside one segment
    assert same.sum() > 19900
    assert np.allclose(dpsi[same], kap[same] * float(s[1] - s[0]), atol=1e-9)
    assert np.sum(dpsi) == pytest.approx(2 * math.pi, abs=1e-6)  # one turn, counter-clockwise
    ds = np.hypot(np.diff(np.asarray(x)), np.diff(np.asarray(y)))
    assert ds.sum() == pytest.approx(float(track.length), rel=1e-6)


def test_global_curvilinear_round_trip(track):
    rng = np.random.default_rng(0)
    n = 2000
    s = rng.uniform(0, float(track.length), n)
    ey = rng.uniform(-0.99, 0.99, n) * float(track.half_width)
    ep = rng.uniform(-1.0, 1.0, n)
    x, y, psi = jax.jit(trk.to_global)(track, s, ey, ep)
    conv = jax.jit(jax.vmap(trk.to_curvilinear, in_axes=(None, 0, 0, 0)))
    s2, ey2, ep2 = conv(track, x, y, psi)
    ds = np.mod(np.asarray(s2) - s + 1.0, float(track.length)) - 1.0
    assert np.max(np.abs(ds)) < 1e-9
    assert np.max(np.abs(np.asarray(ey2) - ey)) < 1e-9
    assert np.max(np.abs(np.asarray(ep2) - ep)) < 1e-9


def test_nearest_point_is_the_closest_centreline_sample(track):
    # brute force against a dense sampling of the centreline, for points near the track
    rng = np.random.default_rng(1)
    sc = np.linspace(0, float(track.length), 40001)[:-1]
    spacing = float(track.length) / 40000
    cx, cy, _ = (np.asarray(a) for a in trk.centerline(track, sc))
    pts = np.asarray(trk.to_global(track, rng.uniform(0, float(track.length), 200),
                                   rng.uniform(-0.6, 0.6, 200), np.zeros(200))[:2]).T
    conv = jax.jit(jax.vmap(trk.to_curvilinear, in_axes=(None, 0, 0, None)))
    _, eys, _ = conv(track, pts[:, 0], pts[:, 1], 0.0)
    for (px, py), ey in zip(pts, np.asarray(eys), strict=True):
        d = np.hypot(cx - px, cy - py)
        # the exact distance is below every sample's and within the sampling error of the best
        assert abs(float(ey)) <= d.min() + 1e-12
        # (sampling error of a circle of curvature k seen from distance e: (1 + e k) h^2 / 8e)
        e = max(abs(float(ey)), spacing)
        kmax = float(jnp.max(jnp.abs(track.seg_kappa)))
        assert d.min() - abs(float(ey)) <= (1 + e * kmax) * spacing**2 / (8 * e) + 1e-12


def test_padding_changes_nothing(track):
    p = trk.pad(track, 9)
    assert p.seg_len.shape == (9,)
    s = jnp.linspace(0, float(track.length) - 1e-9, 301)
    g = jax.jit(trk.to_global)
    for a, b in zip(g(track, s, 0.1, 0.2), g(p, s, 0.1, 0.2), strict=True):
        assert np.allclose(a, b, atol=1e-12)
    x, y, psi = g(track, s, 0.2, 0.1)
    f = jax.jit(jax.vmap(trk.to_curvilinear, in_axes=(None, 0, 0, 0)))
    for a, b in zip(f(track, x, y, psi), f(p, x, y, psi), strict=True):
        assert np.allclose(a, b, atol=1e-12)


def test_progress_unwraps_across_the_finish_line_and_counts_laps():
    o = trk.oval()
    s = trk.unwrap_progress(12.9, 0.05, o.length)
    assert float(s) == pytest.approx(13.05)
    assert int(trk.lap_count(o, s)) == 1
    assert float(trk.unwrap_progress(13.05, 12.95, o.length)) == pytest.approx(12.95)  # backwards
    assert int(trk.lap_count(o, jnp.asarray(38.9))) == 2


def test_lap_times_of_a_constant_speed_trajectory():
    o = trk.oval()
    v, dt = 1.3, 0.1
    s = v * dt * np.arange(400)
    laps = np.asarray(trk.lap_times(o, s, dt, 4))
    assert np.allclose(laps[:3], 13.0 / v, atol=1e-9)
    assert np.isnan(laps[3])  # 400 samples reach 40 m < 4 laps


def test_user_defined_tracks():
    circle = trk.from_segments([2 * math.pi * 2.0], [0.5], half_width=0.3)
    assert float(circle.length) == pytest.approx(4 * math.pi)
    x, y, _ = trk.to_global(circle, jnp.asarray(math.pi * 2.0), 0.0, 0.0)  # halfway round
    assert np.allclose([float(x), float(y)], [0.0, 4.0], atol=1e-12)
    r = 0.5  # rounded rectangle, clockwise
    rect = trk.from_segments([3.0, math.pi * r / 2, 1.0, math.pi * r / 2] * 2,
                             [0.0, -1 / r, 0.0, -1 / r] * 2, half_width=0.2)
    assert float(rect.length) == pytest.approx(8.0 + 2 * math.pi * r)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="closed chain"):
        trk.from_segments([1.0, 2.0], [0.0, 0.0], 0.4)
    with pytest.raises(ValueError, match="lengths"):
        trk.from_segments([1.0, -2.0], [0.0, 0.0], 0.4)
    with pytest.raises(ValueError, match="curvatures: expected shape"):
        trk.from_segments([1.0, 2.0], [0.0], 0.4)
    with pytest.raises(ValueError, match="half_width"):
        trk.from_segments([2 * math.pi], [1.0], 0.0)
    with pytest.raises(ValueError, match="inner edge"):
        trk.from_segments([2 * math.pi], [1.0], 1.5)
    with pytest.raises(ValueError, match="n_segments"):
        trk.pad(trk.l_shape(), 3)
    with pytest.raises(ValueError, match="name"):
        trk.get_track("monza")


def test_on_track():
    o = trk.oval()
    assert bool(trk.on_track(o, 0.39)) and not bool(trk.on_track(o, -0.41))
