"""The von Mises-Fisher distribution on the unit sphere S^(p-1), for rotations as quaternions.

The density of ``x`` on the unit sphere in R^p with mean direction ``mu``
(unit) and concentration ``kappa >= 0`` is

    f(x; mu, kappa) = C_p(kappa) exp(kappa mu . x),
    C_p(kappa) = kappa^(p/2 - 1) / ((2 pi)^(p/2) I_(p/2 - 1)(kappa)),

with ``I_v`` the modified Bessel function of the first kind. The normaliser
is computed in logs from ``scipy.special.ive`` (``I_v(k) exp(-k)``), so it
neither overflows nor underflows for kappa up to 1e4 and beyond; kappa -> 0
gives the uniform density ``1 / area(S^(p-1))``.

Rotations use p = 4 (unit quaternions, ``quat_wxyz``), where q and -q are one
rotation. ``antipodal=True`` makes that explicit: the density is the mixture
``0.5 f(x; mu, kappa) + 0.5 f(x; -mu, kappa)`` (equal on q and -q, and a
proper density on S^3), and fitting first aligns the samples' signs with the
principal axis of their scatter matrix. Sampling ``vMF(mu)`` and then
choosing a sign is sampling that mixture.

Sampling is Wood's (1994) rejection algorithm, valid in any dimension p >= 2.
Fitting is Banerjee et al.'s (2005) approximation of kappa from the mean
resultant length, refined by Newton steps on ``A_p(kappa) = Rbar``, with
``A_p(kappa) = I_(p/2)(kappa) / I_(p/2 - 1)(kappa) = E[mu . x]``.

Everything is vectorised: arrays in, arrays out, float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from graspmatch.exceptions import InputError

__all__ = [
    "VmfFit",
    "align_signs",
    "corrected_resultant",
    "fit_vmf",
    "kappa_from_resultant",
    "mean_resultant_length",
    "sample_vmf",
    "vmf_log_normaliser",
    "vmf_log_pdf",
]

_SMALL_KAPPA = 1e-8  # below this the normaliser is the uniform one to float64 precision


def _check_kappa(kappa, name="kappa") -> np.ndarray:
    k = np.asarray(kappa, dtype=np.float64)
    if not np.all(np.isfinite(k)) or np.any(k < 0):
        raise InputError(f"Expected a finite {name} >= 0, got {kappa!r:.80}")
    return k


def _check_p(p) -> int:
    if int(p) != p or p < 2:
        raise InputError(f"Expected a sphere dimension p >= 2 (S^(p-1) in R^p), got {p!r}")
    return int(p)


def _unit_rows(x, name, tol=1e-6) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim not in (1, 2) or a.shape[-1] < 2:
        raise InputError(f"Expected {name} with shape (p,) or (N, p), p >= 2, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} holds NaN or inf")
    nrm = np.linalg.norm(a, axis=-1)
    if np.any(np.abs(nrm - 1.0) > tol):
        worst = float(np.max(np.abs(nrm - 1.0)))
        raise InputError(f"Expected unit vectors in {name}, got norms off 1 by up to {worst:.2g}; "
                         "normalise them (x / np.linalg.norm(x, axis=-1, keepdims=True))")
    return a / nrm[..., None]


def vmf_log_normaliser(kappa, p) -> np.ndarray:
    """Log of the vMF normaliser ``C_p(kappa)`` on S^(p-1).

    Parameters
    ----------
    kappa : float or array-like, shape (...)
        Concentrations, >= 0.
    p : int
        Ambient dimension (4 for quaternions).

    Returns
    -------
    ndarray, shape (...)
        ``log C_p(kappa)``; at kappa = 0 the log of the uniform density,
        ``-log(area(S^(p-1)))``.
    """
    p = _check_p(p)
    k = _check_kappa(kappa)
    v = p / 2.0 - 1.0
    log_uniform = math.lgamma(p / 2.0) - math.log(2.0) - (p / 2.0) * math.log(math.pi)
    safe = np.maximum(k, _SMALL_KAPPA)
    # log I_v(k) = log(ive(v, k)) + k
    with np.errstate(divide="ignore"):
        log_iv = np.log(special.ive(v, safe)) + safe
    out = v * np.log(safe) - (p / 2.0) * math.log(2.0 * math.pi) - log_iv
    # A second-order series near 0: log C = log_uniform - k^2 / (2 p) + O(k^4)
    return np.where(k < 1e-4, log_uniform - k * k / (2.0 * p), out)


def vmf_log_pdf(x, mu, kappa, antipodal=False) -> np.ndarray:
    """Log-density of unit vectors under a vMF (or its antipodal mixture).

    Parameters
    ----------
    x : array-like, shape (N, p) or (p,)
        Unit vectors.
    mu : array-like, shape (p,) or (N, p)
        Unit mean direction(s), broadcast against ``x``.
    kappa : float or array-like, shape (N,)
        Concentration(s), >= 0.
    antipodal : bool
        Evaluate ``0.5 vMF(mu) + 0.5 vMF(-mu)`` (quaternions: q and -q are one
        rotation), which equals ``f(|mu . x|) (1 + exp(-2 kappa |mu . x|)) / 2``.

    Returns
    -------
    ndarray, shape (N,) or ()
        Log-density with respect to the surface measure of S^(p-1).
    """
    x = _unit_rows(x, "x")
    mu = _unit_rows(mu, "mu")
    if x.shape[-1] != mu.shape[-1]:
        raise InputError(f"Expected x and mu in the same dimension, got {x.shape} and {mu.shape}")
    k = _check_kappa(kappa)
    p = x.shape[-1]
    t = np.sum(x * mu, axis=-1)
    logc = vmf_log_normaliser(k, p)
    if not antipodal:
        return logc + k * t
    at = np.abs(t)
    return logc + k * at + np.log1p(np.exp(-2.0 * k * at)) - math.log(2.0)


def mean_resultant_length(kappa, p) -> np.ndarray:
    """``A_p(kappa) = I_(p/2)(kappa) / I_(p/2-1)(kappa) = E[mu . x]`` for x ~ vMF(mu, kappa).

    Parameters
    ----------
    kappa : float or array-like, shape (...)
    p : int

    Returns
    -------
    ndarray, shape (...)
        In [0, 1): 0 at kappa = 0, about ``1 - (p-1) / (2 kappa)`` for large kappa.
    """
    p = _check_p(p)
    k = _check_kappa(kappa)
    safe = np.maximum(k, _SMALL_KAPPA)
    a = special.ive(p / 2.0, safe) / special.ive(p / 2.0 - 1.0, safe)
    return np.where(k < 1e-6, k / p, a)


def kappa_from_resultant(rbar, p, newton_steps=5) -> np.ndarray:
    """Concentration whose mean resultant length is ``rbar``: solve ``A_p(kappa) = rbar``.

    Starts from Banerjee et al.'s approximation
    ``kappa0 = rbar (p - rbar^2) / (1 - rbar^2)`` and takes ``newton_steps``
    Newton steps with ``A_p'(kappa) = 1 - A_p^2 - (p - 1) A_p / kappa``.

    Parameters
    ----------
    rbar : float or array-like, shape (...)
        Mean resultant lengths in [0, 1).
    p : int
    newton_steps : int

    Returns
    -------
    ndarray, shape (...)
        Maximum-likelihood concentrations (0 where ``rbar`` is 0; large but
        finite as ``rbar`` nears 1).
    """
    p = _check_p(p)
    r = np.asarray(rbar, dtype=np.float64)
    if not np.all(np.isfinite(r)) or np.any(r < 0) or np.any(r > 1):
        raise InputError(f"Expected mean resultant lengths in [0, 1], got {rbar!r:.80}")
    r = np.minimum(r, 1.0 - 1e-12)
    k = r * (p - r * r) / (1.0 - r * r)
    for _ in range(int(newton_steps)):
        a = mean_resultant_length(k, p)
        safe = np.maximum(k, 1e-12)
        da = 1.0 - a * a - (p - 1.0) * a / safe
        step = np.where(da > 1e-300, (a - r) / np.maximum(da, 1e-300), 0.0)
        k = np.maximum(k - step, 0.5 * k)  # never jump below half the current value
    return np.where(r <= 0, 0.0, k)


def align_signs(x, weights=None, reference=None):
    """Flip unit vectors so they lie on one hemisphere (quaternions: one sign per rotation).

    Parameters
    ----------
    x : array-like, shape (N, p)
    weights : array-like, shape (N,), optional
    reference : array-like, shape (p,), optional
        Hemisphere pole. Default: the principal eigenvector of the weighted
        scatter matrix ``sum w x x^T`` (the axis best fitting both signs).

    Returns
    -------
    aligned : ndarray, shape (N, p)
        ``s_i x_i`` with ``s_i = sign(x_i . reference)`` (+1 on ties).
    reference : ndarray, shape (p,)
        The pole used.
    """
    x = _unit_rows(np.atleast_2d(x), "x")
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64)
    if reference is None:
        scatter = (x * w[:, None]).T @ x
        _, vec = np.linalg.eigh(scatter)
        reference = vec[:, -1]
    reference = np.asarray(reference, dtype=np.float64)
    s = np.where(x @ reference < 0, -1.0, 1.0)
    return x * s[:, None], reference


@dataclass(frozen=True)
class VmfFit:
    """A fitted von Mises-Fisher distribution.

    Attributes
    ----------
    mu : ndarray, shape (p,)
        Unit mean direction (for ``antipodal``, the sign with ``mu[0] >= 0``).
    kappa : float
        Concentration.
    rbar : float
        Weighted mean resultant length of the (sign-aligned) samples.
    n_eff : float
        Effective sample size ``(sum w)^2 / sum w^2``.
    antipodal : bool
        Whether the fit treats x and -x as one point.
    """

    mu: np.ndarray
    kappa: float
    rbar: float
    n_eff: float
    antipodal: bool = False

    def log_pdf(self, x) -> np.ndarray:
        """Log-density of ``x`` (N, p) under the fitted distribution."""
        return vmf_log_pdf(x, self.mu, self.kappa, antipodal=self.antipodal)

    def sample(self, n, rng=None) -> np.ndarray:
        """``n`` samples (n, p); antipodal fits return the sign with ``x[0] >= 0``."""
        x = sample_vmf(self.mu, self.kappa, n, rng)
        if self.antipodal:
            x = x * np.where(x[:, :1] < 0, -1.0, 1.0)
        return x


def fit_vmf(x, weights=None, antipodal=False, newton_steps=5, bias_correction=False) -> VmfFit:
    """Fit the mean direction and concentration of a vMF to unit vectors.

    Parameters
    ----------
    x : array-like, shape (N, p)
        Unit vectors (quaternions wxyz for p = 4).
    weights : array-like, shape (N,), optional
        Non-negative sample weights (a kernel's, for a local fit).
    antipodal : bool
        Treat x and -x as one point: align the signs to the principal axis of
        the scatter matrix (:func:`align_signs`) and fit a vMF to the aligned
        samples. That is the maximum-likelihood fit of the antipodal mixture
        when the two halves barely overlap (kappa above about 10 on S^3);
        for flatter distributions it overestimates kappa.
    newton_steps : int
        Newton refinements of Banerjee's approximation.
    bias_correction : bool
        Shrink ``rbar`` for small effective sample sizes before solving for
        kappa: ``rbar_c^2 = max(0, (n_eff rbar^2 - 1) / (n_eff - 1))`` (the
        unbiased estimate of ``A_p^2``). A handful of samples has a mean
        resultant length near 1 by chance alone. With ``n_eff`` at 1 (one
        sample) ``rbar`` is kept as it is.

    Returns
    -------
    VmfFit
    """
    x = _unit_rows(np.atleast_2d(x), "x")
    p = x.shape[1]
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(x),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise InputError(f"Expected non-negative finite weights (N,) = ({len(x)},) with a "
                         f"positive sum, got shape {w.shape}")
    if antipodal:
        x, _ = align_signs(x, w)
    total = w.sum()
    resultant = (w[:, None] * x).sum(axis=0)
    length = float(np.linalg.norm(resultant))
    rbar = min(length / total, 1.0)
    mu = resultant / length if length > 0 else np.eye(p)[0]
    if antipodal and mu[0] < 0:
        mu = -mu
    n_eff = float(total * total / np.sum(w * w))
    r_used = float(corrected_resultant(rbar, n_eff)) if bias_correction else rbar
    kappa = float(kappa_from_resultant(r_used, p, newton_steps))
    return VmfFit(mu, kappa, rbar, n_eff, bool(antipodal))


def corrected_resultant(rbar, n_eff):
    """The mean resultant length with its small-sample bias removed, elementwise.

    Parameters
    ----------
    rbar : array-like
        Mean resultant lengths in [0, 1].
    n_eff : array-like
        Effective numbers of samples behind each length (broadcast with ``rbar``).

    Returns
    -------
    ndarray
        ``sqrt(max(0, (n rbar^2 - 1) / (n - 1)))`` for n effective samples,
        ``rbar`` itself where n <= 1 (one sample alone says nothing of the spread).
    """
    rbar = np.asarray(rbar, dtype=np.float64)
    n = np.asarray(n_eff, dtype=np.float64)
    c = np.sqrt(np.maximum(0.0, (n * rbar * rbar - 1.0) / np.maximum(n - 1.0, 1e-12)))
    return np.where(n > 1.0 + 1e-9, c, rbar)


def _householder_from_e1(x, mu):
    """Reflect rows of ``x`` (frame where the pole is e1) so the pole goes to ``mu`` (rows)."""
    e1 = np.zeros_like(mu)
    e1[:, 0] = 1.0
    u = e1 - mu
    nu2 = np.sum(u * u, axis=1)
    safe = nu2 > 1e-24
    coef = np.where(safe, 2.0 * np.sum(u * x, axis=1) / np.where(safe, nu2, 1.0), 0.0)
    return x - coef[:, None] * u


def sample_vmf(mu, kappa, size=None, rng=None) -> np.ndarray:
    """Draw from von Mises-Fisher distributions by Wood's (1994) algorithm.

    Parameters
    ----------
    mu : array-like, shape (p,) or (M, p)
        Unit mean direction(s).
    kappa : float or array-like, shape (M,)
        Concentration(s), >= 0 (any size: 1e4 and above work).
    size : int, optional
        With a single ``mu`` (p,): the number of samples (default 1). With
        ``M`` rows of ``mu`` (or of ``kappa``): must be None or M, one sample
        per row.
    rng : numpy.random.Generator or int, optional

    Returns
    -------
    ndarray, shape (size, p) or (M, p)
        Unit vectors.
    """
    rng = np.random.default_rng(rng)
    mu_arr = _unit_rows(mu, "mu")
    k = _check_kappa(kappa)
    if k.ndim > 1:
        raise InputError(f"Expected kappa as a scalar or shape (M,), got {k.shape}")
    p = mu_arr.shape[-1]
    rows = max(mu_arr.shape[0] if mu_arr.ndim == 2 else 1, k.size if k.ndim == 1 else 1)
    if mu_arr.ndim == 1 and k.ndim == 0:
        n = 1 if size is None else int(size)
    else:
        if size is not None and int(size) != rows:
            raise InputError(f"Expected size None or {rows} with {rows} rows of mu/kappa, "
                             f"got {size}")
        n = rows
    if n < 0:
        raise InputError(f"Expected size >= 0, got {size}")
    mu_b = np.broadcast_to(mu_arr, (n, p)) if mu_arr.ndim == 2 else np.tile(mu_arr, (n, 1))
    k_b = np.broadcast_to(k, (n,)).astype(np.float64)

    # Wood's envelope: w = mu . x from a transformed Beta((p-1)/2, (p-1)/2).
    d = p - 1.0
    b = d / (2.0 * k_b + np.sqrt(4.0 * k_b * k_b + d * d))  # stable form of (-2k + sqrt(..)) / d
    x0 = (1.0 - b) / (1.0 + b)
    c = k_b * x0 + d * np.log1p(-x0 * x0)
    w = np.empty(n)
    todo = np.arange(n)
    while len(todo):
        z = rng.beta(d / 2.0, d / 2.0, size=len(todo))
        bt, x0t, kt, ct = b[todo], x0[todo], k_b[todo], c[todo]
        wt = (1.0 - (1.0 + bt) * z) / (1.0 - (1.0 - bt) * z)
        u = rng.uniform(size=len(todo))
        ok = kt * wt + d * np.log1p(-x0t * wt) - ct >= np.log(u)
        w[todo[ok]] = wt[ok]
        todo = todo[~ok]
    w = np.clip(w, -1.0, 1.0)
    # A uniform direction orthogonal to e1, scaled to complete the unit vector.
    v = rng.standard_normal((n, p - 1))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    x = np.empty((n, p))
    x[:, 0] = w
    x[:, 1:] = np.sqrt(np.maximum(0.0, (1.0 - w) * (1.0 + w)))[:, None] * v
    x = _householder_from_e1(x, np.ascontiguousarray(mu_b))
    return x / np.linalg.norm(x, axis=1, keepdims=True)
