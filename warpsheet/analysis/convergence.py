"""Extrapolation under mesh refinement: a value measured at spacings h, fitted as
f(h) = f_0 + A h^p, with the continuum value f_0, the order p and honest uncertainties.

The fit is least squares (`scipy.optimize.curve_fit`) over every mesh. The uncertainty
of f_0 (and of p) is the fit's standard error, raised to the change of f_0 when the
coarsest mesh is dropped, whichever is larger; with three meshes the three-point
solution is exact and the fit carries no standard error.

`bracket` makes no assumption on the form of the error: given several discretisations of
one continuum problem, a sequence rising over its finest meshes bounds the limit from
below and one falling bounds it from above, once each is monotone.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq, curve_fit


def richardson(h: np.ndarray, f: np.ndarray) -> dict:
    """f_0 (key ca0), p and their uncertainties from f(h) = f_0 + A h^p (see the module docstring)."""
    order = np.argsort(h)
    h, f = h[order], f[order]
    if len(h) < 3:
        return {
            "ca0": float("nan"),
            "ca0_err": float("nan"),
            "p": float("nan"),
            "p_err": float("nan"),
            "meshes": len(h),
        }

    def model(x, c0, a, p):
        return c0 + a * x**p

    def fit(hh, ff):
        if len(hh) == 3:
            # Exact: the order from the two differences, then Ca_0.
            def g(p):
                return (ff[1] - ff[0]) * (hh[2] ** p - hh[1] ** p) - (ff[2] - ff[1]) * (hh[1] ** p - hh[0] ** p)

            grid = np.linspace(0.2, 6, 300)
            vals = [g(p) for p in grid]
            roots = [brentq(g, grid[i], grid[i + 1]) for i in range(len(grid) - 1) if vals[i] * vals[i + 1] < 0]
            if not roots:
                return float("nan"), float("nan"), float("nan"), float("nan")
            p = roots[0]
            a = (ff[1] - ff[0]) / (hh[1] ** p - hh[0] ** p)
            return ff[0] - a * hh[0] ** p, float("nan"), p, float("nan")
        p0 = (f[0], (f[-1] - f[0]) / (h[-1] - h[0]), 1.0)
        popt, pcov = curve_fit(model, hh, ff, p0=p0, maxfev=20000)
        err = np.sqrt(np.diag(pcov)) if np.all(np.isfinite(pcov)) else [float("nan")] * 3
        return popt[0], err[0], popt[2], err[2]

    c0, c0e, p, pe = fit(h, f)
    c0_drop, _, p_drop, _ = fit(h[:-1], f[:-1]) if len(h) > 3 else (float("nan"),) * 4
    spread = abs(c0 - c0_drop) if np.isfinite(c0_drop) else float("nan")
    err = np.nanmax([c0e, spread]) if np.isfinite([c0e, spread]).any() else float("nan")
    perr = (
        np.nanmax([pe, abs(p - p_drop) if np.isfinite(p_drop) else np.nan])
        if np.isfinite([pe, p_drop]).any()
        else float("nan")
    )
    return {
        "ca0": float(c0),
        "ca0_err": float(err),
        "p": float(p),
        "p_err": float(perr),
        "meshes": int(len(h)),
        "ca0_without_coarsest": float(c0_drop),
        "fit_std_error": float(c0e),
    }


def monotone_limit(values: dict[int, float], min_n: int) -> dict | None:
    """`richardson` over the meshes n >= `min_n` of `values` (n -> f, h = 1/n), or None where
    fewer than three remain, the sequence is not monotone there (no power law describes it),
    the fit gives no finite limit with an order between 0.2 and 6, or the limit's uncertainty
    is not finite or exceeds the range of the values themselves (such a fit says nothing)."""
    ns = np.array(sorted(n for n in values if n >= min_n))
    if len(ns) < 3:
        return None
    f = np.array([values[n] for n in ns])
    steps = np.diff(f)
    if not (np.all(steps > 0) or np.all(steps < 0)):
        return None
    fit = richardson(1.0 / ns, f)
    if not (np.isfinite(fit["ca0"]) and 0.2 < fit["p"] < 6):
        return None
    return fit if np.isfinite(fit["ca0_err"]) and fit["ca0_err"] < abs(f[-1] - f[0]) else None


def bracket(sequences: dict[str, dict[int, float]], last: int = 3) -> dict:
    """Bounds on a common limit from sequences (name -> {n: f}) of discretisations that share
    it. A sequence whose `last` finest meshes rise bounds the limit from below by its finest
    value; one whose finest meshes fall, from above. Sequences with fewer meshes, or that
    turn over them, are listed as `unused`. `lower`/`upper` are (value, name, n) or None;
    `consistent` is False where a lower bound exceeds an upper one (some sequence is not yet
    monotone to its limit, or the limits differ)."""
    lower = upper = None
    unused = []
    for name, values in sequences.items():
        ns = sorted(values)[-last:]
        steps = np.diff([values[n] for n in ns])
        if len(ns) < last or not (np.all(steps > 0) or np.all(steps < 0)):
            unused.append(name)
            continue
        finest = (float(values[ns[-1]]), name, ns[-1])
        if steps[0] > 0 and (lower is None or finest[0] > lower[0]):
            lower = finest
        if steps[0] < 0 and (upper is None or finest[0] < upper[0]):
            upper = finest
    consistent = lower is None or upper is None or lower[0] <= upper[0]
    return {"lower": lower, "upper": upper, "consistent": consistent, "unused": unused}
