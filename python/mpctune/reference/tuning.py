"""On-line tuning of the output penalisation ``Qy`` (DESIGN §2.6, paper §4).

Per step ``k`` (after the first):

* prediction error ``e_k = y_k − C (A_{k-1} x_{k-1} + B_{k-1} u_{k-1})``;
* raw estimate ``Ĉ_k = e_k e_kᵀ`` (eq. 20);
* filter ``C̃_k = λ C̃_{k-1} + (1 − λ) φ Ĉ_k`` (eq. 22), ``C̃_0 = d₀ I``
  (:func:`filter_covariance`);
* law (:func:`penalisation`): with ``C̃ = V Λ Vᵀ`` and ``Λ_f = max(Λ, min_dispersion)``,
  ``"precision"``: ``Qy = V Λ_f⁻¹ Vᵀ`` (eq. 17, ``Qy = C̃⁻¹``);
  ``"factor"``: ``Qy = V Λ_f⁻² Vᵀ`` (``C̃⁻¹`` is the square-root weight of eq. (4)).

Forgetting and half-time are linked by ``λ^{ℓ½} = 1/2`` (eq. 23).
"""

from __future__ import annotations

import math

import numpy as np

from mpctune._core import DISPERSION_FLOOR

from ._state import field, open_payload, payload, restoring
from ._validate import check_array, check_real

#: Default forgetting factor λ (paper: 0.93 ⇔ half-time ≈ 9.55 steps).
DEFAULT_FORGETTING = 0.93
LAWS = ("precision", "factor")


class CovarianceTuning:
    """Parameters of the on-line ``Qy`` tuning.

    Parameters
    ----------
    forgetting : float, optional
        Forgetting factor ``λ`` in (0, 1).
    half_time : float, optional (keyword)
        Half-time ``ℓ½ > 0`` in steps; ``λ = 2^{−1/ℓ½}``. Give at most one of
        ``forgetting`` / ``half_time``; with neither, ``λ = 0.93``.
    phi : float, optional
        Scale ``φ > 0`` of the raw estimate (see :func:`calibrate_phi`). Default 1.
    initial_dispersion : float, optional
        ``d₀ > 0``, start ``C̃_0 = d₀ I``. Default 100 (paper).
    law : {"precision", "factor"}, optional
        ``Qy = C̃⁻¹`` or ``Qy = C̃⁻²``. Default ``"precision"``.
    min_dispersion : float, optional
        Floor ``>= 0`` on the eigenvalues of ``C̃`` used to form ``Qy``. Default 1e-9.

    Raises
    ------
    ValueError
        Naming the argument that is out of range or conflicting.
    """

    def __init__(
        self,
        forgetting=None,
        *,
        half_time=None,
        phi=1.0,
        initial_dispersion=100.0,
        law="precision",
        min_dispersion=1e-9,
    ):
        if forgetting is not None and half_time is not None:
            raise ValueError("forgetting: give only one of forgetting / half_time")
        if half_time is not None:
            half_time = check_real("half_time", half_time)
            if half_time <= 0.0:
                raise ValueError(f"half_time: must be > 0 but found {half_time}")
            lam = 2.0 ** (-1.0 / half_time)
            if not 0.0 < lam < 1.0:  # ℓ½ so small/large that λ rounds to 0 or 1
                raise ValueError(f"half_time: gives forgetting {lam} outside (0, 1)")
        else:
            lam = DEFAULT_FORGETTING if forgetting is None else check_real("forgetting", forgetting)
            if not 0.0 < lam < 1.0:
                raise ValueError(f"forgetting: must be in (0, 1) but found {lam}")
        phi = check_real("phi", phi)
        if phi <= 0.0:
            raise ValueError(f"phi: must be > 0 but found {phi}")
        d0 = check_real("initial_dispersion", initial_dispersion)
        if d0 <= 0.0:
            raise ValueError(f"initial_dispersion: must be > 0 but found {d0}")
        dmin = check_real("min_dispersion", min_dispersion)
        if dmin < 0.0:
            raise ValueError(f"min_dispersion: must be >= 0 but found {dmin}")
        if not isinstance(law, str) or law not in LAWS:
            raise ValueError(f"law: must be one of {LAWS} but found {law!r}")
        power = 1.0 if law == "precision" else 2.0  # Qy = d^-1 or d^-2 must be representable
        for name, d in (("initial_dispersion", d0), ("min_dispersion", dmin)):
            with np.errstate(over="ignore"):
                if d > 0.0 and not np.isfinite(d**-power):
                    raise ValueError(f"{name}: {d:e} is too small for the {law} law")
        self._forgetting = lam
        self._phi = phi
        self._d0 = d0
        self._law = law
        self._dmin = dmin

    @property
    def forgetting(self):
        """float: forgetting factor ``λ``."""
        return self._forgetting

    @property
    def half_time(self):
        """float: half-time ``ℓ½ = −1 / log₂ λ`` in steps."""
        return -1.0 / math.log2(self._forgetting)

    @property
    def phi(self):
        """float: scale ``φ`` of the raw estimate."""
        return self._phi

    @property
    def initial_dispersion(self):
        """float: ``d₀`` of ``C̃_0 = d₀ I``."""
        return self._d0

    @property
    def law(self):
        """str: ``"precision"`` or ``"factor"``."""
        return self._law

    @property
    def min_dispersion(self):
        """float: eigenvalue floor applied when forming ``Qy``."""
        return self._dmin

    def __eq__(self, other):
        if not isinstance(other, CovarianceTuning):
            return NotImplemented
        return (self._forgetting, self._phi, self._d0, self._law, self._dmin) == (
            other._forgetting,
            other._phi,
            other._d0,
            other._law,
            other._dmin,
        )

    __hash__ = None

    def _params(self):
        """dict: the constructor's keyword arguments that rebuild these parameters.

        The one list used by pickling and ``repr`` (a new constructor argument is added here).
        """
        return {
            "forgetting": self._forgetting,
            "phi": self._phi,
            "initial_dispersion": self._d0,
            "law": self._law,
            "min_dispersion": self._dmin,
        }

    def __reduce__(self):
        return (type(self)._from_state, (payload(_FORMAT, params=self._params()),))

    @classmethod
    def _from_state(cls, state):
        """Parameters from a ``__reduce__`` payload (``ValueError`` if foreign or corrupt)."""
        d = open_payload(state, _FORMAT)
        return restoring(_FORMAT, lambda: cls(**field(d, _FORMAT, "params")))

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self._params().items())
        return f"CovarianceTuning({args})"


_FORMAT = "mpctune.reference.CovarianceTuning"


def calibrate_phi(errors):
    """Calibrate ``φ = ny / mean_k(e_kᵀ e_k)`` from a record of nominal errors.

    With this ``φ`` the filtered covariance in nominal operation has trace ≈ ``ny``
    (``E[φ e eᵀ]`` has unit mean eigenvalue), so the tuned ``Qy`` sits near ``I``.

    Parameters
    ----------
    errors : array_like, shape (M, ny)
        One-step prediction errors, ``M >= 1``.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Naming ``errors`` if empty, non-finite or identically zero.
    """
    e = check_array("errors", errors, (None, None))
    if e.shape[0] < 1 or e.shape[1] < 1:
        raise ValueError(f"errors: expected (M, ny) with M, ny >= 1 but found {e.shape}")
    mean_sq = float(np.mean(np.sum(e * e, axis=1)))
    if mean_sq <= 0.0:
        raise ValueError("errors: all errors are zero, phi is undefined")
    return e.shape[1] / mean_sq


def filter_covariance(cov, e, forgetting, phi):
    """One step of the exponential-forgetting filter (eq. 22).

    ``C̃_k = λ C̃_{k-1} + (1 − λ) φ e_k e_kᵀ``.

    Parameters
    ----------
    cov : ndarray, shape (ny, ny)
        Previous filtered covariance ``C̃_{k-1}``.
    e : ndarray, shape (ny,)
        Prediction error ``e_k``.
    forgetting : float
        ``λ``.
    phi : float
        ``φ``.

    Returns
    -------
    ndarray, shape (ny, ny)
        ``C̃_k`` (a new array), kept normal: a diagonal entry below ``DISPERSION_FLOOR``
        (``mpctune._core.DISPERSION_FLOOR``, 1e-280) is raised to it and an off-diagonal
        entry of smaller magnitude set to zero.
    """
    cov = np.asarray(cov, dtype=float)
    e = np.asarray(e, dtype=float)
    out = forgetting * cov + (1.0 - forgetting) * phi * np.outer(e, e)
    # Keep C̃ normal (issue 16; the argument is at CovarianceTuning::filter in rust/tuning.rs):
    # a diagonal entry below the floor is raised to it, a smaller off-diagonal one set to 0.
    # NaN compares false and stays NaN.
    diagonal = np.eye(out.shape[0], dtype=bool)
    out[diagonal & (out < DISPERSION_FLOOR)] = DISPERSION_FLOOR
    out[~diagonal & (np.abs(out) < DISPERSION_FLOOR)] = 0.0
    return out


def penalisation(cov, law, min_dispersion):
    """Quadratic output penalisation ``Qy`` from the filtered covariance ``C̃``.

    ``C̃ = V Λ Vᵀ`` (symmetric eigen-decomposition), ``Λ_f = max(Λ, min_dispersion)``;
    ``"precision"``: ``Qy = V Λ_f⁻¹ Vᵀ``; ``"factor"``: ``Qy = V Λ_f⁻² Vᵀ``. The full
    matrix is returned (off-diagonal elements are tuned too). ``cov`` is not modified.

    Parameters
    ----------
    cov : ndarray, shape (ny, ny)
        Filtered covariance ``C̃`` (symmetric PSD).
    law : {"precision", "factor"}
    min_dispersion : float
        Eigenvalue floor. With 0 a singular ``C̃`` gives infinite entries; keep it > 0
        when ``C̃`` may become singular.

    Returns
    -------
    ndarray, shape (ny, ny)
        Symmetric ``Qy``.
    """
    if law not in LAWS:
        raise ValueError(f"law: must be one of {LAWS} but found {law!r}")
    cov = np.asarray(cov, dtype=float)
    lam, v = np.linalg.eigh(0.5 * (cov + cov.T))
    lam_f = np.maximum(lam, min_dispersion)
    power = 1.0 if law == "precision" else 2.0
    with np.errstate(divide="ignore"):
        d = lam_f ** (-power)
    qy = (v * d) @ v.T
    return 0.5 * (qy + qy.T)
