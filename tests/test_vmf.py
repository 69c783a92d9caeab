"""von Mises-Fisher on S^(p-1): densities against scipy and quadrature, moments, fits."""

import math

import numpy as np
import pytest
from scipy import integrate, special, stats

from graspmatch.exceptions import InputError
from graspmatch.learn.vmf import (
    align_signs,
    fit_vmf,
    kappa_from_resultant,
    mean_resultant_length,
    sample_vmf,
    vmf_log_normaliser,
    vmf_log_pdf,
)


def _unit(rng, shape):
    x = rng.standard_normal(shape)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _log_area(p):
    """log of the area of S^(p-1)."""
    return math.log(2.0) + (p / 2.0) * math.log(math.pi) - math.lgamma(p / 2.0)


@pytest.mark.parametrize("p", [2, 3, 4, 5, 8])
@pytest.mark.parametrize("kappa", [1e-3, 0.3, 1.0, 10.0, 100.0, 1000.0])
def test_log_pdf_matches_scipy(rng, p, kappa):
    mu = _unit(rng, p)
    x = np.vstack([_unit(rng, (50, p)), mu, -mu])
    ours = vmf_log_pdf(x, mu, kappa)
    ref = stats.vonmises_fisher(mu, kappa).logpdf(x)
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-9)


def test_log_normaliser_limits_and_large_kappa():
    for p in (2, 3, 4, 7):
        # kappa -> 0: the uniform density, continuous across the series branch
        np.testing.assert_allclose(vmf_log_normaliser(0.0, p), -_log_area(p), atol=1e-14)
        below, above = vmf_log_normaliser([0.99e-4, 1.01e-4], p)
        assert abs(below - above) < 1e-9
    # large kappa: I_v(k) ~ e^k / sqrt(2 pi k) (1 - (4v^2 - 1) / (8k)), so
    # log C_p(k) = (p-1)/2 log(k / 2pi) - k - log(1 - (4v^2-1)/(8k)) + O(1/k^2)
    for p in (3, 4):
        v = p / 2 - 1
        for k in (1e4, 1e5, 1e6, 1e8):
            got = float(vmf_log_normaliser(k, p))
            want = ((p - 1) / 2 * math.log(k / (2 * math.pi)) - k
                    - math.log1p(-(4 * v * v - 1) / (8 * k)))
            assert math.isfinite(got)
            assert abs(got - want) < 1e-6
    # the density at the mode stays finite at large kappa
    mu = np.array([1.0, 0, 0, 0])
    assert np.isfinite(vmf_log_pdf(mu, mu, 1e5))


@pytest.mark.parametrize("p", [3, 4, 5])
@pytest.mark.parametrize("kappa", [0.0, 0.5, 5.0, 80.0, 2000.0, 1e4])
def test_density_integrates_to_one_by_quadrature(p, kappa):
    # With t = mu . x, the surface element is area(S^(p-2)) (1 - t^2)^((p-3)/2) dt.
    logc = float(vmf_log_normaliser(kappa, p))
    log_area_rim = _log_area(p - 1)

    def f(t):
        return math.exp(logc + kappa * t + log_area_rim) * (1 - t * t) ** ((p - 3) / 2)

    edge = 1.0 - min(1.0, 50.0 / max(kappa, 1e-9))
    pieces = [(-1.0, edge), (edge, 1.0)] if edge > -1.0 else [(-1.0, 1.0)]
    total = sum(integrate.quad(f, a, b, limit=200, epsabs=1e-13)[0] for a, b in pieces if b > a)
    assert total == pytest.approx(1.0, rel=1e-7)


@pytest.mark.parametrize("antipodal", [False, True])
def test_density_integrates_to_one_by_monte_carlo(rng, antipodal):
    p, n = 4, 400_000
    x = _unit(rng, (n, p))  # uniform on S^3
    mu = _unit(rng, p)
    for kappa in (0.5, 3.0):
        vals = np.exp(vmf_log_pdf(x, mu, kappa, antipodal=antipodal) + _log_area(p))
        se = vals.std() / math.sqrt(n)
        assert abs(vals.mean() - 1.0) < 5 * se + 1e-12


def test_antipodal_density_is_even_and_a_mixture(rng):
    mu = _unit(rng, 4)
    x = _unit(rng, (20, 4))
    for kappa in (0.1, 4.0, 300.0, 5e4):
        a = vmf_log_pdf(x, mu, kappa, antipodal=True)
        np.testing.assert_allclose(a, vmf_log_pdf(-x, mu, kappa, antipodal=True), rtol=1e-12)
        mix = np.logaddexp(vmf_log_pdf(x, mu, kappa), vmf_log_pdf(x, -mu, kappa)) - math.log(2)
        np.testing.assert_allclose(a, mix, rtol=1e-10, atol=1e-10)


def test_mean_resultant_length_is_the_bessel_ratio():
    k = np.array([1e-8, 1e-3, 0.5, 3.0, 40.0, 600.0])
    for p in (2, 3, 4, 6):
        want = special.iv(p / 2, k) / special.iv(p / 2 - 1, k)
        np.testing.assert_allclose(mean_resultant_length(k, p), want, rtol=1e-8)
    # beyond iv's range, the asymptotic 1 - (p-1)/(2k)
    big = np.array([1e4, 1e6])
    np.testing.assert_allclose(mean_resultant_length(big, 4), 1 - 3 / (2 * big), rtol=1e-8)


def test_kappa_from_resultant_inverts_the_ratio():
    k = np.logspace(-3, 5, 40)
    for p in (2, 3, 4, 10):
        back = kappa_from_resultant(mean_resultant_length(k, p), p)
        np.testing.assert_allclose(back, k, rtol=1e-6)
    assert kappa_from_resultant(0.0, 4) == 0.0


@pytest.mark.parametrize("p", [2, 3, 4, 6])
@pytest.mark.parametrize("kappa", [0.0, 0.7, 8.0, 150.0, 1e4, 1e5])
def test_sample_moments(rng, p, kappa):
    n = 40_000
    mu = _unit(rng, p)
    x = sample_vmf(mu, kappa, n, rng)
    assert x.shape == (n, p)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-12)
    t = x @ mu
    a = float(mean_resultant_length(kappa, p))
    # E[t] = A_p(kappa); E[t^2] = 1 - (p - 1) A_p(kappa) / kappa (1/p at kappa = 0)
    et2 = 1.0 / p if kappa == 0 else 1.0 - (p - 1) * a / kappa
    assert abs(t.mean() - a) < 5 * t.std() / math.sqrt(n) + 1e-12
    assert abs((t * t).mean() - et2) < 5 * (t * t).std() / math.sqrt(n) + 1e-12
    # the part orthogonal to mu averages to zero (the distribution is rotationally symmetric)
    perp = x - t[:, None] * mu
    assert np.linalg.norm(perp.mean(axis=0)) < 6 * math.sqrt((1 - et2) / n)


@pytest.mark.parametrize("kappa", [2.0, 60.0])
def test_samples_agree_with_scipy_sampler(rng, kappa):
    mu = _unit(rng, 4)
    ours = sample_vmf(mu, kappa, 5000, rng) @ mu
    ref = stats.vonmises_fisher(mu, kappa).rvs(5000, random_state=rng) @ mu
    assert stats.ks_2samp(ours, ref).pvalue > 1e-3


def test_one_sample_per_row(rng):
    mu = np.eye(4)
    kappa = np.array([1e5, 1e5, 1e5, 0.0])
    x = sample_vmf(mu, kappa, rng=rng)
    assert x.shape == (4, 4)
    assert np.all(np.sum(x[:3] * mu[:3], axis=1) > 0.99)
    with pytest.raises(InputError, match="size None or 4"):
        sample_vmf(mu, kappa, 5, rng)


@pytest.mark.parametrize("kappa", [5.0, 50.0, 500.0, 5000.0])
def test_fit_recovers_mean_and_concentration(rng, kappa):
    p, n = 4, 20_000
    mu = _unit(rng, p)
    fit = fit_vmf(sample_vmf(mu, kappa, n, rng))
    # the mean direction's angular error is about sqrt((p-1) / (n kappa A))
    se = math.sqrt((p - 1) / (n * kappa * float(mean_resultant_length(kappa, p))))
    assert math.acos(min(1.0, float(fit.mu @ mu))) < 5 * se
    assert fit.kappa == pytest.approx(kappa, rel=0.05)
    assert fit.n_eff == pytest.approx(n)


def test_antipodal_fit_on_random_signs(rng):
    mu = _unit(rng, 4)
    x = sample_vmf(mu, 50.0, 20_000, rng)
    x *= rng.choice([-1.0, 1.0], size=(len(x), 1))
    plain = fit_vmf(x)
    assert plain.kappa < 2.0  # the two signs cancel
    fit = fit_vmf(x, antipodal=True)
    assert abs(float(fit.mu @ mu)) > 0.999
    assert fit.mu[0] >= 0
    assert fit.kappa == pytest.approx(50.0, rel=0.05)
    s = fit.sample(100, rng)
    assert np.all(s[:, 0] >= 0)


def test_weights_act_as_repetition(rng):
    x = sample_vmf(_unit(rng, 4), 20.0, 50, rng)
    w = rng.integers(1, 4, size=50)
    a = fit_vmf(x, weights=w.astype(float))
    b = fit_vmf(np.repeat(x, w, axis=0))
    np.testing.assert_allclose(a.mu, b.mu, atol=1e-12)
    assert a.kappa == pytest.approx(b.kappa, rel=1e-10)


def test_bias_correction_lowers_small_sample_concentration(rng):
    mu = _unit(rng, 4)
    raw, corrected = [], []
    for _ in range(200):
        x = sample_vmf(mu, 30.0, 5, rng)
        raw.append(fit_vmf(x).kappa)
        corrected.append(fit_vmf(x, bias_correction=True).kappa)
    # five samples overestimate kappa badly; the correction brings the median near 30
    assert np.median(raw) > 1.2 * 30.0
    assert abs(np.median(corrected) - 30.0) < abs(np.median(raw) - 30.0)
    one = fit_vmf(mu[None], bias_correction=True)
    assert one.kappa > 1e6  # a single sample keeps its resultant length of 1


def test_align_signs_puts_rows_on_one_hemisphere(rng):
    mu = _unit(rng, 4)
    x = sample_vmf(mu, 100.0, 30, rng) * rng.choice([-1.0, 1.0], size=(30, 1))
    aligned, pole = align_signs(x)
    assert abs(pole @ mu) > 0.99
    assert np.all(aligned @ pole >= 0)


def test_inputs_are_checked():
    mu = np.array([1.0, 0, 0, 0])
    with pytest.raises(InputError, match="unit vectors"):
        vmf_log_pdf(np.array([2.0, 0, 0, 0]), mu, 1.0)
    with pytest.raises(InputError, match="kappa >= 0"):
        sample_vmf(mu, -1.0, 3)
    with pytest.raises(InputError, match="p >= 2"):
        vmf_log_normaliser(1.0, 1)
    with pytest.raises(InputError, match="same dimension"):
        vmf_log_pdf(np.array([1.0, 0, 0]), mu, 1.0)


def test_corrected_resultant_is_fit_vmfs_correction(rng):
    """The vectorised correction the sampler uses is the one fit_vmf applies."""
    from graspmatch.learn.vmf import corrected_resultant, fit_vmf, kappa_from_resultant

    for n in (1, 2, 5, 40):
        x = rng.normal(size=(n, 3)) + [3.0, 0.0, 0.0]
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        fixed = fit_vmf(x, bias_correction=True)
        want = kappa_from_resultant(corrected_resultant(fixed.rbar, fixed.n_eff), 3)
        assert fixed.kappa == pytest.approx(float(want), rel=1e-6)
    rb = np.array([0.9, 0.5, 0.2])
    ne = np.array([1.0, 4.0, 2.0])
    np.testing.assert_allclose(corrected_resultant(rb, ne),
                               [0.9, np.sqrt((4 * 0.25 - 1) / 3), 0.0])
