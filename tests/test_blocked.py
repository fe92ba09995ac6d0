"""Blocked-period statistics (wecjax.blocked) on records whose periods are known by construction,
and the same record folded in one chunk or in several."""

import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax import blocked, pto

DT = 0.01
P_HP, P_LP = 18e6, 0.5e6


def _record(params, periods, gap=1.0, x_b=0.1):
    """A record of blocked periods, each (amplitude [m], whole cycles, valve that ends it): in
    each, X rings at omega_n(x_b) about x_b, starting at rest at its top. Before it the buoy
    decelerates steadily to that rest with valve A1 open (so dV/dt is continuous at entry);
    after it the ending valve is open (its drop +1 MPa) and the buoy holds still."""
    body = params.body
    mass = float(body.mass + body.added_mass_inf)
    omega = float(pto.natural_frequency(x_b, params.cylinder, params.oil.bulk_modulus, mass, body.hydrostatic_stiffness))
    shut_a, shut_b = 9e6, 11e6  # both chambers between P_LP and P_HP: every valve shut
    m = int(round(gap / DT))
    parts = []  # (x, v, P_A, P_B) pieces

    def piece(x, v, p_a, p_b):
        parts.append((x, v, np.full(x.size, p_a), np.full(x.size, p_b)))

    for amplitude, cycles, valve in periods:
        a = -amplitude * omega**2  # the deceleration that brings it to rest at the top
        tau = (np.arange(m) - m) * DT  # up to the period's start
        piece(x_b + amplitude + 0.5 * a * tau**2, a * tau, P_HP + 1e6, shut_b)
        t = np.arange(int(round(cycles * 2 * np.pi / omega / DT))) * DT
        piece(x_b + amplitude * np.cos(omega * t), -amplitude * omega * np.sin(omega * t), shut_a, shut_b)
        a_open = {"A1": P_HP + 1e6, "A2": P_LP - 1e6}.get(valve, shut_a)
        b_open = {"B1": P_HP + 1e6, "B2": P_LP - 1e6}.get(valve, shut_b)
        piece(np.full(m, x_b + amplitude), np.zeros(m), a_open, b_open)
    x, v, p_a, p_b = (np.concatenate(a) for a in zip(*parts))
    obs = {"P_A": p_a, "P_B": p_b, "P_HP": np.full(x.size, P_HP), "P_LP": np.full(x.size, P_LP)}
    return x, v, obs, omega


def _fold(params, x, v, obs, levels, cuts):
    """Fold the record chunk by chunk, the chunks meeting at the samples ``cuts``."""
    import equinox as eqx
    import jax

    # Jitted: run op by op, each chunk's length compiles every operation again.
    fold = jax.jit(blocked.fold_blocked, static_argnums=(5, 7))
    sums = blocked.zeros(len(levels), 0)
    bounds = [0, *cuts, x.size - 1]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        part = slice(lo, hi + 1)  # a chunk's last sample is the next one's first
        o = {k: jnp.asarray(a[part]) for k, a in obs.items()}
        sums = eqx.tree_at(lambda s: s.psd, sums, jnp.zeros((hi - lo) // 2 + 1))  # periodograms are not compared here
        sums = fold(sums, jnp.asarray(x[part]), jnp.asarray(v[part]), o, jnp.ones(hi - lo, bool), False, params, DT, jnp.asarray(levels))
    return sums


@pytest.fixture(scope="module")
def record(params):
    periods = [(0.01, 3, "A1"), (0.02, 1, "B2"), (0.005, 2, "A2"), (0.03, 4, "B1"), (0.015, 1, "A1")]
    return periods, *_record(params, periods)


def test_periods_cycles_amplitudes_and_exits_of_a_known_record(params, record):
    periods, x, v, obs, omega = record
    levels = np.arange(-10, 11) * 0.02
    sums = _fold(params, x, v, obs, levels, cuts=[])
    assert float(sums.periods) == len(periods)
    # The record's last gap leaves the last period closed; each period's whole cycles are counted.
    assert float(sums.cycles) == sum(c for _, c, _ in periods)
    amplitudes = [a for a, _, _ in periods]
    # delta = (m + A_inf) |dV/dt| / (K_fluid(X) + S) is the distance from equilibrium: each period's
    # largest is its amplitude, to K_fluid's variation over the swing (2 % over +-3 cm here: the
    # record rings at omega_n(x_b) throughout) and the difference quotient (0.1 %).
    assert float(sums.amplitude_sum) == pytest.approx(sum(amplitudes), rel=0.03)
    assert blocked.histogram_median(sums.amplitude_hist) == pytest.approx(np.median(amplitudes), rel=0.15)
    assert float(sums.entry_amplitude) == pytest.approx(sum(amplitudes), rel=0.03)  # each starts at its top
    ends = {name: sum(1 for _, _, e in periods if e == name) for name in blocked.VALVES}
    assert dict(zip(blocked.VALVES, np.asarray(sums.exits).tolist())) == ends
    blocked_time = sum(int(round(c * 2 * np.pi / omega / DT)) - 1 for _, c, _ in periods) * DT
    assert float(sums.time) == pytest.approx(blocked_time, abs=1e-9)
    # (P_HP - P_LP) A_p (1 + alpha) / K_fluid at each entry position, the top of the first swing.
    k = [float(pto.fluid_stiffness(0.1 + a, params.cylinder, params.oil.bulk_modulus)) for a in amplitudes]
    dead = [(P_HP - P_LP) * float(params.cylinder.piston_area) * 1.75 / kk for kk in k]
    assert float(sums.dead_band) / float(sums.entries) == pytest.approx(np.mean(dead), rel=1e-9)


@pytest.mark.slow
def test_per_period_records_agree_with_the_streaming_sums(params, record):
    """blocked.periods (numpy, one dict per period) against fold_blocked's sums of the same record,
    and against the record's construction."""
    periods, x, v, obs, omega = record
    levels = np.arange(-10, 11) * 0.02
    sums = _fold(params, x, v, obs, levels, cuts=[101, 333])
    rows = blocked.periods(np.arange(x.size) * DT, x, v, obs, params)
    assert len(rows) == len(periods) == float(sums.periods)
    assert [r["cycles"] for r in rows] == [c for _, c, _ in periods]
    assert [r["ended_by"] for r in rows] == [[e] for _, _, e in periods]
    np.testing.assert_allclose(sum(r["amplitude"] for r in rows), float(sums.amplitude_sum), rtol=1e-12)
    np.testing.assert_allclose(sum(r["entry_amplitude"] for r in rows), float(sums.entry_amplitude), rtol=1e-12)
    np.testing.assert_allclose(sum(r["duration"] for r in rows), float(sums.time), rtol=1e-12)
    np.testing.assert_allclose([r["amplitude"] for r in rows], [a for a, _, _ in periods], rtol=0.03)


def test_crossings_inside_blocked_periods_are_counted_directly(params, record):
    periods, x, v, obs, _ = record
    levels = np.array([0.09, 0.1, 0.11, 0.12])
    sums = _fold(params, x, v, obs, levels, cuts=[])
    shut = np.all(np.stack([obs["P_A"] - P_HP, P_LP - obs["P_A"], obs["P_B"] - P_HP, P_LP - obs["P_B"]]) <= 0, axis=0)
    inside = shut[:-1] & shut[1:]
    direct = [np.sum(inside & ((x[:-1] - c) * (x[1:] - c) < 0)) for c in levels]
    np.testing.assert_array_equal(np.asarray(sums.crossings), direct)
    assert direct[1] > 10  # the level at the rest position is crossed many times


@pytest.mark.slow
def test_folding_in_chunks_counts_each_period_once(params, record):
    _, x, v, obs, _ = record
    levels = np.arange(-10, 11) * 0.02
    whole = _fold(params, x, v, obs, levels, cuts=[])
    # Cuts inside periods (one period spanning two cuts) and in the gaps.
    chunked = _fold(params, x, v, obs, levels, cuts=[37, 120, 121, 400, 401, 650])
    for name in ("periods", "cycles", "amplitude_hist", "amplitude_sum", "entries", "entry_amplitude", "exits", "time", "crossings"):
        np.testing.assert_allclose(np.asarray(getattr(chunked, name)), np.asarray(getattr(whole, name)), rtol=1e-12, err_msg=name)


def test_histogram_median_against_numpy():
    rng = np.random.default_rng(0)
    values = 10 ** rng.normal(-2, 0.4, 2001)
    hist, _ = np.histogram(values, blocked.AMPLITUDE_BINS)
    assert blocked.histogram_median(hist) == pytest.approx(np.median(values), rel=0.05)  # a tenth of a decade per bin
    assert np.isnan(blocked.histogram_median(np.zeros_like(hist)))


@pytest.mark.slow
def test_incompressible_has_blocked_periods_but_no_hfo(params):
    """The stuck model's blocked periods count (time, periods) while its HFO is zero by
    definition (no oil spring), from a short fused ensemble of both models, each with the
    preset ``wecjax run`` gives it."""
    from wecjax import montecarlo as mc
    from wecjax.fused import presets

    levels = mc.default_levels(params, 0.05)
    s = mc.StreamSettings(duration=200.0, t_start=50.0)
    keys = wecjax.montecarlo.jax.random.split(wecjax.montecarlo.jax.random.PRNGKey(1), 2)
    sea = wecjax.SeaState(hs=4.25, tp=9.5)
    out = {}
    for model in (wecjax.Compressible(), wecjax.Incompressible()):
        sums = mc.ensemble_statistics(params, sea, keys, levels, model=model, settings=s, solver=presets.for_model(model.name, s.rtol))
        out[model.name] = mc.monte_carlo(sums, levels)
    c, i = out["compressible"], out["incompressible"]
    assert 0.05 < i["blocked_fraction"] < 0.5 and 0.05 < c["blocked_fraction"] < 0.5  # Fig. 7's flat stretches
    assert i["hfo_amplitude_mean"] == 0 and i["hfo_cycles_per_blocked_period"] == 0
    assert 1e-3 < c["hfo_amplitude_median"] < 0.1  # millimetres to centimetres (docs/hfo.md)
    assert np.all(i["blocked_crossing_rate"] == 0)  # a stuck buoy crosses nothing


def test_paired_ratio_interval_covers_the_true_ratio():
    """montecarlo.paired_ratio's delta-method 95 % interval, on paired samples with a known ratio
    of means (b ~ N(1, 0.1), a = 1.3 b + N(0, 0.02): strongly paired, like two models on the same
    waves), covers it in 93-97 % of 2000 draws of 16 pairs, and is much narrower than the
    interval that ignores the pairing."""
    from wecjax import montecarlo as mc

    rng = np.random.default_rng(1)
    hits, widths, unpaired = 0, [], []
    for _ in range(2000):
        b = rng.normal(1.0, 0.1, 16)
        a = 1.3 * b + rng.normal(0.0, 0.02, 16)
        ratio, half = mc.paired_ratio(a, b)
        hits += abs(ratio - 1.3) <= half
        widths.append(half)
        unpaired.append(1.3 * np.hypot(mc.confidence_interval(a)[2] / a.mean(), mc.confidence_interval(b)[2] / b.mean()))
    assert 0.93 <= hits / 2000 <= 0.97
    assert np.median(widths) < 0.3 * np.median(unpaired)
    with pytest.raises(ValueError, match="paired_ratio"):
        mc.paired_ratio(np.ones(3), np.ones(4))
