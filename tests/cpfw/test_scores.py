"""cpfw.scores against closed forms: CRPS of a Gaussian, coverage and PIT of calibrated samples."""

import numpy as np
import pytest
from scipy.stats import chi2, norm

import cpfw
from cpfw import ParameterError, scores
from cpfw.scores import ScoreCollector, WeightedSample


def brute_crps(x, w, y):
    """sum_i w_i |x_i - y| - 1/2 sum_ij w_i w_j |x_i - x_j|, per component, in O(N^2)."""
    w = w / w.sum()
    first = np.einsum("i,id->d", w, np.abs(x - y))
    pair = np.abs(x[:, None, :] - x[None, :, :])
    return first - 0.5 * np.einsum("i,j,ijd->d", w, w, pair)


def test_sorted_crps_equals_the_double_sum():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 6)) * [1, 2, 0.1, 5, 1, 1]
    x[:, 4] = np.round(x[:, 4])  # ties
    x[:, 5] = 0.7  # all equal
    w = rng.dirichlet(np.full(300, 0.3))
    y = rng.normal(size=6)
    y[4] = x[3, 4]  # the truth on a tied value
    got = scores.crps(WeightedSample(x, w), y)
    np.testing.assert_allclose(got, brute_crps(x, w, y), rtol=0, atol=1e-12)
    assert got[5] == pytest.approx(abs(0.7 - y[5]), abs=1e-12)  # a point mass: |x - y|
    # unnormalised weights give the same score (the sample normalises them)
    np.testing.assert_allclose(scores.crps(WeightedSample(x, 7.0 * w), y), got, atol=1e-12)


def test_crps_of_a_gaussian_sample_approaches_the_closed_form():
    """Equal weights, N draws of N(m, s^2). E[CRPS_N] = CRPS + s / (sqrt(pi) N) (the V-statistic's
    bias, E|X - X'| = 2 s / sqrt(pi)); its error is, to first order, the mean of the influence
    values |x_i - y| - E_X'|X' - x_i|, with E|X' - x| = s [z (2 Phi(z) - 1) + 2 phi(z)],
    z = (x - m) / s. Tolerance: 4 standard errors of that mean (estimated from the sample)."""
    rng = np.random.default_rng(1)
    N, m, s = 200_000, 1.5, 2.0
    y = m + s * np.array([-2.0, -0.5, 0.0, 1.5])
    x = m + s * rng.standard_normal((N, y.size))
    got = scores.crps(WeightedSample(x, np.ones(N)), y)
    want = scores.crps_gaussian(m, s, y)
    z = (x - m) / s
    mean_abs = s * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z))
    infl = np.abs(x - y) - mean_abs
    se = infl.std(axis=0, ddof=1) / np.sqrt(N)
    bias = s / (np.sqrt(np.pi) * N)
    assert np.all(np.abs(got - want - bias) < 4 * se), (got - want, se)
    # the closed form itself at y = m: s (sqrt(2) - 1) / sqrt(pi)
    assert scores.crps_gaussian(0.0, 1.0, 0.0) == pytest.approx((np.sqrt(2) - 1) / np.sqrt(np.pi))


def _binomial_ok(k, n, p, sigmas=4.0):
    return abs(k / n - p) < sigmas * np.sqrt(p * (1 - p) / n)


def test_coverage_of_a_calibrated_ensemble_is_nominal():
    """Truth and N = 99 members i.i.d. N(0, 1) in each of T trials (components): the central
    interval [x_(a), x_(b)] from the generalised inverse covers with probability (b - a)/(N + 1),
    exactly 0.5 and 0.9 for N = 99; T trials give a binomial count."""
    rng = np.random.default_rng(2)
    N, T = 99, 20_000
    s = WeightedSample(rng.standard_normal((N, T)), np.ones(N))
    y = rng.standard_normal(T)
    for level in scores.LEVELS:
        k = int(scores.covered(s, y, level).sum())
        assert _binomial_ok(k, T, level), (level, k / T)
    # an overconfident ensemble (std 0.5 against a truth of std 1) is caught
    narrow = WeightedSample(0.5 * rng.standard_normal((N, T)), np.ones(N))
    assert scores.covered(narrow, y, 0.9).mean() < 0.65  # about 2 Phi(0.82) - 1 = 0.59


def test_coverage_of_a_weighted_sample_is_nominal():
    """Importance weights: proposal N(0, 2^2), target N(0, 1), w ∝ phi(x) / q(x), N = 2000.
    The weighted quantile q_p is within 4 sqrt(p (1 - p) / ESS) / phi(Phi^-1(p)) of the target's
    (its asymptotic standard error with the effective sample size); given the interval, the
    coverage of T = 4000 fresh N(0, 1) truths is binomial with p = Phi(hi) - Phi(lo)."""
    rng = np.random.default_rng(3)
    N, T = 2000, 4000
    x = 2.0 * rng.standard_normal(N)
    w = np.exp(-0.5 * x**2 + 0.5 * (x / 2.0) ** 2)
    ess = w.sum() ** 2 / np.sum(w**2)
    s = WeightedSample(x[:, None], w)  # one sample (d = 1), scored against T truths
    y = rng.standard_normal(T)
    for level in scores.LEVELS:
        lo, hi = scores.central_interval(s, level)
        for end, q in ((lo[0], 0.5 * (1 - level)), (hi[0], 0.5 * (1 + level))):
            tol = 4 * np.sqrt(q * (1 - q) / ess) / norm.pdf(norm.ppf(q))
            assert abs(end - norm.ppf(q)) < tol, (level, end, norm.ppf(q), tol)
        k = int(scores.covered(s, y, level).sum())
        p = norm.cdf(hi[0]) - norm.cdf(lo[0])
        assert _binomial_ok(k, T, p), (level, k / T, p)
        assert abs(p - level) < 0.05  # and that probability is close to nominal


def test_pit_of_calibrated_draws_is_uniform():
    """Equal weights, N = 99: the PIT is (#members below)/N, uniform on {0, 1/99, ..., 1}, which
    puts exactly 1/10 in each of the 10 bins; a chi-square test (9 dof) at the 0.1 % level with a
    fixed seed. An overdispersed truth gives a U-shaped histogram that the same test rejects."""
    rng = np.random.default_rng(4)
    N, T = 99, 20_000
    s = WeightedSample(rng.standard_normal((N, T)), np.ones(N))
    counts = scores.rank_histogram(scores.pit(s, rng.standard_normal(T), rng.random(T)))
    assert counts.sum() == T and counts.shape == (10,)
    stat = np.sum((counts - T / 10) ** 2 / (T / 10))
    assert stat < chi2.ppf(0.999, 9), counts
    wide = scores.rank_histogram(scores.pit(s, 2.0 * rng.standard_normal(T), rng.random(T)))
    assert np.sum((wide - T / 10) ** 2 / (T / 10)) > chi2.ppf(0.999, 9)
    assert wide[0] > 2 * T / 10 and wide[-1] > 2 * T / 10


def test_pit_is_randomised_at_ties():
    x = np.zeros((50, 4000))  # every member at the truth: the PIT is the tie-breaking uniform
    u = np.random.default_rng(5).random(4000)
    v = scores.pit(WeightedSample(x, np.ones(50)), np.zeros(4000), u)
    np.testing.assert_allclose(v, u, atol=1e-12)
    x = np.array([[0.0], [1.0], [1.0], [2.0]])
    w = np.array([0.1, 0.2, 0.3, 0.4])
    assert scores.pit(WeightedSample(x, w), np.array([1.0]), np.array([0.5]))[0] == pytest.approx(
        0.1 + 0.5 * 0.5
    )


def test_weighted_quantile_interval_ends():
    x = np.arange(1.0, 11.0)[:, None]  # 1..10, equal weights: C_k = k / 10
    s = WeightedSample(x, np.ones(10))
    lo, hi = scores.central_interval(s, 0.5)  # q_0.25 = x_(3), q_0.75 = x_(8)
    assert (lo[0], hi[0]) == (3.0, 8.0)
    lo, hi = scores.central_interval(s, 0.9)  # q_0.05 = x_(1), q_0.95 = x_(10)
    assert (lo[0], hi[0]) == (1.0, 10.0)
    with pytest.raises(ParameterError) as info:
        scores.central_interval(s, 1.0)
    assert info.value.parameter == "level"
    with pytest.raises(ParameterError):
        WeightedSample(x, np.zeros(10))


def test_collector_scores_each_step_without_changing_the_filter():
    model = cpfw.make_model("lorenz96", d_x=8, n_obs=12, rng=0)
    data = cpfw.simulate(model, rng=1)
    truth = data["truth"].values[1:]
    plain = cpfw.make_filter("bootstrap", model, N=40, rng=2).batch_filter(data["y"])
    col = ScoreCollector(truth, np.random.default_rng(9))
    scored = cpfw.make_filter("bootstrap", model, N=40, rng=2).batch_filter(
        data["y"], keep_particles=[3, 12], step_callback=col
    )
    assert scored["mean"].equals(plain["mean"])  # the callback draws from its own stream
    ds = col.dataset()
    assert np.all(np.isfinite(ds["crps_time"])) and ds["rank_hist"].sum() == 12 * 8
    for k, n in enumerate((3, 12)):  # the step's score is the score of the kept sample
        s = WeightedSample(scored["particles"].values[k], np.exp(scored["log_weights"].values[k]))
        assert float(ds["crps_time"][n - 1]) == pytest.approx(np.mean(scores.crps(s, truth[n - 1])))
    assert 0 <= float(ds["coverage"].sel(level=0.9)) <= 1
    assert float(ds["crps"]) == pytest.approx(float(ds["crps_time"].mean()))


def test_covered_levels_is_covered_at_each_level():
    """All levels in one pass give covered() of each level, exactly, with ties among members and
    truths on an interval's ends (equal weights of 1/N put C_k on the quantile probabilities)."""
    rng = np.random.default_rng(7)
    levels = (0.5, 0.8, 0.9, 0.2)
    for N in (1, 2, 10, 20, 57):
        x = rng.integers(-3, 4, size=(N, 6)).astype(float)  # ties
        for w in (np.ones(N), rng.random(N) + 0.01):
            s = WeightedSample(x, w)
            y = rng.integers(-3, 4, size=6).astype(float)
            got = scores.covered_levels(s, y, levels)
            assert got.shape == (len(levels), 6)
            for j, a in enumerate(levels):
                np.testing.assert_array_equal(got[j], scores.covered(s, y, a))
    with pytest.raises(cpfw.ParameterError, match="levels"):
        scores.covered_levels(s, y, (0.5, 1.0))


class _Sample:
    """A stand-in filter whose ``weighted_sample`` gives the next (x, w) of a list."""

    def __init__(self, samples):
        self.samples = iter(samples)

    def weighted_sample(self):
        return next(self.samples)


def _reference_step(x, w, y, u, levels, bins):
    """What ScoreCollector scored a step with before its compiled pass (issue 23): the public
    functions on a WeightedSample. None when the step is not scored."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(w)) and w.sum() > 0) or w.min() < 0:
        return None
    s = WeightedSample(x, w)
    return (
        float(np.mean(scores.crps(s, y))),
        np.count_nonzero(scores.covered_levels(s, y, levels), axis=1),
        scores.rank_histogram(scores.pit(s, y, u), bins),
    )


def _samples(rng):
    """(x, w, y) cases: sizes around numpy's pairwise blocks (8, 128), ties in the members and
    the truth on a member, zero weights, equal weights, and samples that are not scored."""
    out = []
    for n in (1, 2, 7, 8, 9, 16, 50, 127, 128, 129, 136, 300, 1000):
        for d in (1, 3):
            x = rng.normal(size=(n, d)) * 10.0 ** rng.integers(-3, 3, size=d)
            w = rng.dirichlet(np.full(n, 0.5)) * 10.0 ** rng.integers(-5, 5)
            y = rng.normal(size=d)
            out.append((x, w, y))
            xt = np.round(x * 2) / 2  # ties
            wz = w.copy()
            wz[rng.random(n) < 0.3] = 0.0
            if wz.sum() == 0:
                wz[0] = 1.0
            yt = xt[rng.integers(n)].copy()  # the truth on a tied member value
            out.append((xt, wz, yt))
            out.append((x, np.full(n, 1.0 / n), y))  # an ensemble
    x = rng.normal(size=(20, 2))
    for bad in ("nan_x", "inf_w", "neg_w", "zero_w"):
        w = np.full(20, 0.05)
        xb = x.copy()
        if bad == "nan_x":
            xb[3, 1] = np.nan
        elif bad == "inf_w":
            w[2] = np.inf
        elif bad == "neg_w":
            w[2] = -0.01
        else:
            w[:] = 0.0
        out.append((xb, w, rng.normal(size=2)))
    return out


@pytest.mark.parametrize("levels", [(0.5, 0.9), (0.2, 0.5, 0.8, 0.95)])
def test_collector_gives_the_public_functions_numbers_bit_for_bit(levels):
    """The collector's compiled pass (cpfw._scores_numba) against the numpy functions it
    replaces, step by step: the same CRPS bits, interval hits and PIT bins, and the same steps
    left unscored."""
    rng = np.random.default_rng(42)
    cases = _samples(rng)
    by_d = {}
    for case in cases:
        by_d.setdefault(case[0].shape[1], []).append(case)
    n_scored = 0
    for d, group in by_d.items():
        truth = np.stack([y for _, _, y in group])
        col = ScoreCollector(truth, np.random.default_rng(7), levels=levels, bins=10)
        u_rng = np.random.default_rng(7)  # the collector's PIT uniforms, one row a step
        pit_total = np.zeros(10, dtype=np.int64)
        filt = _Sample([(x, w) for x, w, _ in group])
        for step, (x, w, y) in enumerate(group):
            col(filt)
            want = _reference_step(x, w, y, u_rng.random(d), levels, 10)
            if want is None:
                assert np.isnan(col.crps_time[step]) and col.n_scored[step] == 0
                assert not col.hits[:, step].any()
                continue
            n_scored += 1
            assert col.crps_time[step] == want[0], (d, step)  # bits, not a tolerance
            np.testing.assert_array_equal(col.hits[:, step], want[1])
            pit_total += want[2]
            assert col.n_scored[step] == d
        np.testing.assert_array_equal(col.pit_counts, pit_total)
    assert n_scored == len(cases) - 4


def test_pairwise_sum_is_numpys_sum():
    from cpfw._scores_numba import pairwise_sum

    rng = np.random.default_rng(1)
    for n in list(range(0, 140)) + [255, 256, 257, 1000, 4099]:
        a = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, size=n)
        assert pairwise_sum(a, 0, n) == np.sum(a), n
        assert n < 2 or pairwise_sum(a, 1, n - 1) == np.sum(a[1:]), n


def test_the_collectors_mean_crps_is_nanmeans_number():
    """ScoreCollector.arrays' mean CRPS (np.nanmean's steps written out, issue 23 round 6) is
    np.nanmean's number bit for bit, over arrays of many sizes (numpy's pairwise summation
    blocks), scales and NaN fractions."""
    rng = np.random.default_rng(23)
    collector = ScoreCollector(np.zeros((1, 1)), rng)
    collector.n_scored[:] = 1
    for _ in range(400):
        n = int(rng.integers(1, 300))
        a = rng.standard_normal(n) * 10 ** rng.uniform(-8, 8)
        a[rng.random(n) < rng.random()] = np.nan
        if np.isnan(a).all():
            continue
        collector.crps_time = a
        got = collector.arrays()[0]["crps"][1]
        assert float(got) == float(np.nanmean(a))
