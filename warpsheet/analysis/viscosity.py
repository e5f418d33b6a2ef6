"""What the sheets add to a dilute suspension's viscosity: the stresslet per sheet and the
intrinsic viscosity in the imposed flow (extensional viscosity for uniaxial extension).

In a dilute suspension of force- and torque-free particles (Batchelor 1970) the bulk
stress is `sigma = -p I + 2 eta E + n <S>`, n the number of sheets per volume and S the
stresslet of one sheet: the symmetric, traceless part of its force dipole. With F_i the
force node i exerts on the fluid, the fluid exerts -F_i on the sheet, so

    S = sym(D) - tr(D)/3 I,   D = -sum_i F_i X_i^T   (warpsheet.core.observables.force_dipole).

The trace goes into the pressure. The extra rate of work per volume is n S:E, against
2 eta E:E from the solvent. The intrinsic viscosity, per number density and scaled by a^3
(a sheet has no volume, so a volume fraction is not defined),

    [eta] = S:E / (2 eta a^3 E:E),  so  eta_eff = eta (1 + [eta] n a^3) + O((n a^3)^2)

for the viscosity that the flow's own dissipation measures. For uniaxial extension
E = rate diag(-1/2, -1/2, 1) this is the extensional viscosity,
eta_E = (sigma_zz - (sigma_xx + sigma_yy)/2) / rate = 3 eta (1 + [eta] n a^3): the
Trouton ratio rises from 3 by 3 [eta] n a^3. A sphere gives [eta] = (10/3) pi (per
volume fraction phi = n (4/3) pi a^3: Einstein's 5/2).

Units of the engine (a = 1, eta = 1, G = 1, rate = Ca): D is in G a^2 and
[eta] = D:E_hat / (2 Ca E_hat:E_hat) with E_hat = sym(velocity gradient) of the scene.

Reference: a rigid circular disc of radius a lying in the plane of the stretching axis
(the sheet at rest, or a stiff sheet at Ca -> 0). With the traction of the flat-disc
problem, f = B x / sqrt(a^2 - r^2) (exact for a linear in-plane velocity: the disc's
single layer maps an isotropic B to (pi/16) B x and a traceless B to (3 pi/32) B x on the
disc), the disc that holds the in-plane part of the flow still has
S = eta rate a^3 diag(-8/3, 0, 8) (x across, y normal, z along the stretching axis,
before removing the trace), so [eta] = (28/3) / 3 = 28/9. tests/analysis/test_viscosity.py checks
the single-layer constants by quadrature and the engine against 28/9.
"""

from __future__ import annotations

import numpy as np

# [eta] of a rigid disc in the plane that contains the uniaxial stretching axis (see above).
RIGID_DISC_IN_PLANE = 28.0 / 9.0
# Its dipole, sym part, in units of eta rate a^3 (x across, y along the normal, z along the axis).
RIGID_DISC_DIPOLE = np.diag([-8.0 / 3.0, 0.0, 8.0])


def stresslet(dipole) -> np.ndarray:
    """The stresslet of one sheet: symmetric, traceless part of its force dipole (3x3, or (..., 3, 3))."""
    d = np.asarray(dipole, dtype=np.float64)
    sym = 0.5 * (d + np.swapaxes(d, -1, -2))
    trace = np.trace(sym, axis1=-2, axis2=-1)
    return sym - trace[..., None, None] / 3.0 * np.eye(3)


def intrinsic_viscosity(dipole, velocity_gradient, ca: float):
    """[eta] = S:E / (2 E:E) per sheet (a = eta = 1), E = ca sym(velocity_gradient); the
    intrinsic extensional viscosity for uniaxial extension. Works on one dipole (3x3) or a
    series (T, 3, 3). The velocity gradient is the scene's (rate 1), ca its strain rate."""
    grad = np.asarray(velocity_gradient, dtype=np.float64)
    if grad.shape != (3, 3) or not np.all(np.isfinite(grad)):
        raise ValueError(f"velocity_gradient: expected a finite 3x3 array, got shape {grad.shape}")
    if not (np.isfinite(ca) and ca > 0):
        raise ValueError(f"ca = {ca!r}: the strain rate must be a finite number > 0")
    e_hat = 0.5 * (grad + grad.T)
    norm = float(np.sum(e_hat * e_hat))
    if norm == 0.0:
        raise ValueError("velocity_gradient: its symmetric part is zero (a pure rotation has no viscosity to measure)")
    s = stresslet(dipole)
    return np.einsum("...ij,ij->...", s, e_hat) / (2.0 * ca * norm)
