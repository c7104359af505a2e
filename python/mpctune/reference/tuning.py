"""On-line tuning of the output penalisation ``Qy`` (DESIGN §2.6, paper §4).

Per step ``k`` (after the first):

* prediction error ``e_k = y_k − C (A_{k-1} x_{k-1} + B_{k-1} u_{k-1})``;
* raw estimate ``Ĉ_k = e_k e_kᵀ`` (eq. 20);
* filter ``C̃_k = λ C̃_{k-1} + (1 − λ) φ Ĉ_k`` (eq. 22), ``C̃_0 = d₀ I``
  (:func:`filter_covariance`);
* law (:func:`penalisation`): with ``C̃ = V Λ Vᵀ`` and
  ``Λ_f = clip(Λ, min_dispersion, max_dispersion)``, ``Qy = q₀ V Λ_f^{-p} Vᵀ``:
  ``"precision"``: ``p = 1`` (eq. 17, ``Qy = C̃⁻¹`` when ``q₀ = 1``);
  ``"factor"``: ``p = 2`` (``C̃⁻¹`` is the square-root weight of eq. (4));
  ``"power"``: free ``p > 0`` (ours, DESIGN §2.8).

Forgetting and half-time are linked by ``λ^{ℓ½} = 1/2`` (eq. 23). With an ``attack``
forgetting ``λ_a``, the filter uses ``λ_a`` instead of ``λ`` whenever the new sample is
larger than the estimate, ``φ‖e_k‖² > tr C̃_{k-1}``.
"""

from __future__ import annotations

import math

import numpy as np

from mpctune import _core
from mpctune._core import DISPERSION_FLOOR

from ._state import field, open_payload, payload, restoring
from ._validate import MpctuneError, check_array, check_choice, check_real

#: Default forgetting factor λ (paper: 0.93 ⇔ half-time ≈ 9.55 steps).
DEFAULT_FORGETTING = 0.93
LAWS = ("precision", "factor", "power")
#: Exponent ``p`` each law fixes; ``"power"`` takes it as a parameter.
FIXED_EXPONENTS = {"precision": 1.0, "factor": 2.0}
#: Largest exponent accepted (the core's ``MAX_EXPONENT``).
MAX_EXPONENT = _core.MAX_EXPONENT
#: Default exponent of the ``"power"`` law (the core's ``DEFAULT_POWER_EXPONENT``).
DEFAULT_POWER_EXPONENT = _core.DEFAULT_POWER_EXPONENT


def _forgetting(name, half_name, forgetting, half_time, default):
    """``λ`` from ``forgetting`` or ``half_time`` (at most one of them; else ``default``)."""
    if forgetting is not None and half_time is not None:
        raise MpctuneError(f"{name}: give only one of {name} / {half_name}")
    if half_time is not None:
        half_time = check_real(half_name, half_time)
        if half_time <= 0.0:
            raise MpctuneError(f"{half_name}: must be > 0 but found {half_time}")
        lam = 2.0 ** (-1.0 / half_time)
        if not 0.0 < lam < 1.0:  # ℓ½ so small/large that λ rounds to 0 or 1
            raise MpctuneError(f"{half_name}: gives forgetting {lam} outside (0, 1)")
        return lam
    lam = default if forgetting is None else check_real(name, forgetting)
    if not 0.0 < lam < 1.0:
        raise MpctuneError(f"{name}: must be in (0, 1) but found {lam}")
    return lam


def law_weight(d, law, exponent, level):
    """Quadratic weight ``q₀ d^{-p}`` the law makes of dispersions ``d`` (no clamping).

    Parameters
    ----------
    d : array_like
        Dispersions (eigenvalues of ``C̃``).
    law : {"precision", "factor", "power"}
    exponent : float
        ``p`` of the ``"power"`` law (ignored by the others).
    level : float
        ``q₀``.

    Returns
    -------
    ndarray

    Examples
    --------
    >>> from mpctune.reference.tuning import law_weight
    >>> law_weight([4.0], "precision", None, 1.0), law_weight([4.0], "power", 0.5, 2.0)
    (array([0.25]), array([1.]))
    """
    d = np.asarray(d, dtype=float)
    with np.errstate(divide="ignore", over="ignore"):
        if law == "precision":
            return level / d
        if law == "factor":
            return level / (d * d)
        return level * d ** (-exponent)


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
    law : {"precision", "factor", "power"}, optional
        ``Qy = q₀ C̃^{-p}`` with ``p = 1`` (precision, eq. 17), ``p = 2`` (factor) or
        ``p = exponent`` (power). Default ``"precision"``.
    min_dispersion : float, optional
        Floor ``>= 0`` on the eigenvalues of ``C̃`` used to form ``Qy``. Default 1e-9.
    exponent : float, optional
        ``p > 0`` of the ``"power"`` law (default 0.5); the other laws fix it.
    level : float, optional
        ``q₀ > 0``, the tuned ``Qy`` at ``C̃ = I`` (default 1).
    max_dispersion : float, optional
        Ceiling ``> min_dispersion`` on the eigenvalues used to form ``Qy`` (default ``inf``).
    attack, attack_half_time : float, optional
        Forgetting ``λ_a`` (or its half-time) used instead of ``λ`` when the sample exceeds the
        estimate, ``φ‖e‖² > tr C̃``; default ``λ`` (the paper's symmetric filter).

    Raises
    ------
    ValueError
        Naming the argument that is out of range or conflicting.

    Examples
    --------
    >>> from mpctune.reference import CovarianceTuning
    >>> t = CovarianceTuning(half_time=9.55, phi=1e4)
    >>> round(t.forgetting, 4), t.law, t.exponent
    (0.93, 'precision', 1.0)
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
        exponent=None,
        level=1.0,
        max_dispersion=math.inf,
        attack=None,
        attack_half_time=None,
    ):
        lam = _forgetting("forgetting", "half_time", forgetting, half_time, DEFAULT_FORGETTING)
        lam_a = (
            None
            if attack is None and attack_half_time is None
            else _forgetting("attack", "attack_half_time", attack, attack_half_time, lam)
        )
        phi = check_real("phi", phi)
        if phi <= 0.0:
            raise MpctuneError(f"phi: must be > 0 but found {phi}")
        d0 = check_real("initial_dispersion", initial_dispersion)
        if d0 <= 0.0:
            raise MpctuneError(f"initial_dispersion: must be > 0 but found {d0}")
        dmin = check_real("min_dispersion", min_dispersion)
        if dmin < 0.0:
            raise MpctuneError(f"min_dispersion: must be >= 0 but found {dmin}")
        check_choice("law", law, LAWS)
        fixed = FIXED_EXPONENTS.get(law)
        if exponent is None:
            p = DEFAULT_POWER_EXPONENT if fixed is None else fixed
        else:
            p = check_real("exponent", exponent)
            if p <= 0.0:
                raise MpctuneError(f"exponent: must be > 0 but found {p}")
            if p > MAX_EXPONENT:
                raise MpctuneError(f"exponent: must be <= {MAX_EXPONENT} but found {p}")
            if fixed is not None and p != fixed:
                raise MpctuneError(
                    f"exponent: the {law} law fixes the exponent to {fixed}; "
                    f"use law='power' for {p}"
                )
        q0 = check_real("level", level)
        if q0 <= 0.0:
            raise MpctuneError(f"level: must be > 0 but found {q0}")
        dmax = check_real("max_dispersion", max_dispersion, allow_inf=True)
        if not dmax > dmin:
            raise MpctuneError(
                f"max_dispersion: must be > min_dispersion = {dmin} but found {dmax}"
            )
        if q0 < np.finfo(float).tiny:
            raise MpctuneError(f"level: must be a normal number but found {q0:e}")
        # Qy = q0 d^-p and its square root must be normal positive numbers wherever the clamp
        # lets the eigenvalues go: at d0 (clamped), at the floor and at the ceiling.
        for name, d in (
            ("max_dispersion", dmax),
            ("min_dispersion", dmin),
            ("initial_dispersion", min(max(d0, dmin), dmax)),
        ):
            if not (0.0 < d < math.inf):
                continue
            w = float(law_weight(d, law, p, q0))
            with np.errstate(over="ignore", under="ignore"):
                root = math.sqrt(q0) * float(np.float64(d) ** (-0.5 * p))
            tiny = np.finfo(float).tiny
            if not (math.isfinite(w) and math.isfinite(root) and w >= tiny and root >= tiny):
                what = "underflows" if math.isfinite(w) else "overflows"
                raise MpctuneError(
                    f"{name}: at {d:e} the {law} law (level {q0:e}, exponent {p}) "
                    f"gives Qy = {w:e}, which {what}"
                )
        self._forgetting = lam
        self._phi = phi
        self._d0 = d0
        self._law = law
        self._dmin = dmin
        self._exponent = p
        self._level = q0
        self._dmax = dmax
        self._attack = lam_a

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
        """str: ``"precision"``, ``"factor"`` or ``"power"``."""
        return self._law

    @property
    def min_dispersion(self):
        """float: eigenvalue floor applied when forming ``Qy``."""
        return self._dmin

    @property
    def exponent(self):
        """float: exponent ``p`` of ``Qy = q₀ C̃^{-p}`` (1 precision, 2 factor)."""
        return self._exponent

    @property
    def level(self):
        """float: level ``q₀``, the tuned ``Qy`` at ``C̃ = I``."""
        return self._level

    @property
    def max_dispersion(self):
        """float: eigenvalue ceiling applied when forming ``Qy`` (``inf``: none)."""
        return self._dmax

    @property
    def attack(self):
        """float: ``λ_a``, used when the sample exceeds the estimate (``λ`` unless given)."""
        return self._forgetting if self._attack is None else self._attack

    @property
    def attack_half_time(self):
        """float: half-time of the attack, ``−1 / log₂ λ_a`` in steps."""
        return -1.0 / math.log2(self.attack)

    def _key(self):
        return (
            self._forgetting,
            self._phi,
            self._d0,
            self._law,
            self._dmin,
            self._exponent,
            self._level,
            self._dmax,
            self._attack,
        )

    def replace(
        self,
        *,
        forgetting=None,
        half_time=None,
        phi=None,
        initial_dispersion=None,
        law=None,
        min_dispersion=None,
        exponent=None,
        level=None,
        max_dispersion=None,
        attack=None,
        attack_half_time=None,
    ):
        """A copy with some fields replaced (same keywords as the constructor).

        An attack equal to ``λ`` follows a new ``λ``; a law change resets the exponent to
        that law's unless ``exponent`` is given.

        Parameters
        ----------
        forgetting, half_time, phi, initial_dispersion, law, min_dispersion, exponent, level, \
max_dispersion, attack, attack_half_time : optional
            As the constructor; ``None`` keeps the current value.

        Returns
        -------
        CovarianceTuning

        Raises
        ------
        ValueError
            As the constructor.

        Examples
        --------
        >>> from mpctune.reference import CovarianceTuning
        >>> CovarianceTuning(phi=2.0).replace(law="power", exponent=0.25).exponent
        0.25
        """
        if forgetting is None and half_time is None:
            forgetting = self._forgetting
        if attack is None and attack_half_time is None:
            attack = self._attack  # None follows a new λ; an explicit attack is kept
        new_law = self._law if law is None else law
        if exponent is None and new_law == self._law:
            exponent = self._exponent
        return CovarianceTuning(
            forgetting,
            half_time=half_time,
            phi=self._phi if phi is None else phi,
            initial_dispersion=self._d0 if initial_dispersion is None else initial_dispersion,
            law=new_law,
            min_dispersion=self._dmin if min_dispersion is None else min_dispersion,
            exponent=exponent,
            level=self._level if level is None else level,
            max_dispersion=self._dmax if max_dispersion is None else max_dispersion,
            attack=attack,
            attack_half_time=attack_half_time,
        )

    @staticmethod
    def from_errors(errors, **kwargs):
        """The recommended tuning from nominal prediction errors.

        See :func:`mpctune.autosetup.from_errors`; this twin builds it from
        ``mpctune.reference`` objects (``backend="reference"``).

        Parameters
        ----------
        errors : array_like, shape (M, ny)
            Nominal one-step prediction errors.
        **kwargs
            As :func:`mpctune.autosetup.from_errors`.

        Returns
        -------
        CovarianceTuning

        Examples
        --------
        >>> import numpy as np
        >>> from mpctune.reference import CovarianceTuning
        >>> e = np.random.default_rng(0).normal(0, 1e-3, (200, 2))
        >>> t = CovarianceTuning.from_errors(e, level=0.05)
        >>> type(t).__module__, t.law, t.level
        ('mpctune.reference.tuning', 'power', 0.05)
        """
        from mpctune.autosetup import from_errors

        kwargs.setdefault("backend", "reference")
        return from_errors(errors, **kwargs)

    def __eq__(self, other):
        if not isinstance(other, CovarianceTuning):
            return NotImplemented
        return self._key() == other._key()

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
            **({"exponent": self._exponent} if self._law == "power" else {}),
            **({"level": self._level} if self._level != 1.0 else {}),
            **({"max_dispersion": self._dmax} if math.isfinite(self._dmax) else {}),
            **({"attack": self._attack} if self._attack is not None else {}),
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

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import calibrate_phi
    >>> calibrate_phi(np.array([[0.01, 0.0], [0.0, 0.02], [0.01, 0.02]]))  # 2 / mean(eᵀe)
    6000.0
    """
    e = check_array("errors", errors, (None, None))
    if e.shape[0] < 1 or e.shape[1] < 1:
        raise MpctuneError(f"errors: expected (M, ny) with M, ny >= 1 but found {e.shape}")
    mean_sq = float(np.mean(np.sum(e * e, axis=1)))
    if mean_sq <= 0.0:
        raise MpctuneError("errors: all errors are zero, phi is undefined")
    return e.shape[1] / mean_sq


def filter_covariance(cov, e, forgetting, phi, attack=None):
    """One step of the exponential-forgetting filter (eq. 22).

    ``C̃_k = λ C̃_{k-1} + (1 − λ) φ e_k e_kᵀ``, with ``λ_a = attack`` in place of ``λ``
    when ``φ‖e_k‖² > tr C̃_{k-1}``.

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
    attack : float, optional
        ``λ_a``; default ``λ`` (the paper's symmetric filter).

    Returns
    -------
    ndarray, shape (ny, ny)
        ``C̃_k`` (a new array), kept normal: a diagonal entry below ``DISPERSION_FLOOR``
        (``mpctune._core.DISPERSION_FLOOR``, 1e-280) is raised to it and an off-diagonal
        entry of smaller magnitude set to zero.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import filter_covariance
    >>> filter_covariance(np.eye(2), np.array([1.0, 0.0]), 0.5, 2.0).tolist()  # ½ I + ½ 2 e eᵀ
    [[1.5, 0.0], [0.0, 0.5]]
    """
    cov = np.asarray(cov, dtype=float)
    e = np.asarray(e, dtype=float)
    lam = forgetting
    if attack is not None and attack != forgetting:
        if phi * float(np.sum(e * e)) > float(np.trace(cov)):
            lam = attack
    out = lam * cov + (1.0 - lam) * phi * np.outer(e, e)
    # Keep C̃ normal (issue 16; the argument is at CovarianceTuning::filter in rust/mpc/tuning.rs):
    # a diagonal entry below the floor is raised to it, a smaller off-diagonal one set to 0.
    # NaN compares false and stays NaN.
    diagonal = np.eye(out.shape[0], dtype=bool)
    out[diagonal & (out < DISPERSION_FLOOR)] = DISPERSION_FLOOR
    out[~diagonal & (np.abs(out) < DISPERSION_FLOOR)] = 0.0
    return out


def penalisation(cov, law, min_dispersion, *, exponent=None, level=1.0, max_dispersion=math.inf):
    """Quadratic output penalisation ``Qy`` from the filtered covariance ``C̃``.

    ``C̃ = V Λ Vᵀ`` (symmetric eigen-decomposition),
    ``Λ_f = clip(Λ, min_dispersion, max_dispersion)``, ``Qy = q₀ V Λ_f^{-p} Vᵀ`` with
    ``p = 1`` (``"precision"``), ``2`` (``"factor"``) or ``exponent`` (``"power"``). The
    full matrix is returned (off-diagonal elements are tuned too). ``cov`` is not modified.

    Parameters
    ----------
    cov : ndarray, shape (ny, ny)
        Filtered covariance ``C̃`` (symmetric PSD).
    law : {"precision", "factor", "power"}
    min_dispersion : float
        Eigenvalue floor. With 0 a singular ``C̃`` gives infinite entries; keep it > 0
        when ``C̃`` may become singular.
    exponent : float, optional
        ``p`` of the ``"power"`` law (default 0.5); ignored by the other laws.
    level : float, optional
        ``q₀`` (default 1).
    max_dispersion : float, optional
        Eigenvalue ceiling (default ``inf``).

    Returns
    -------
    ndarray, shape (ny, ny)
        Symmetric ``Qy``.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import penalisation
    >>> cov = np.diag([4.0, 0.25])
    >>> penalisation(cov, "precision", 1e-9).tolist(), penalisation(cov, "factor", 1e-9).tolist()
    ([[0.25, 0.0], [0.0, 4.0]], [[0.0625, 0.0], [0.0, 16.0]])
    >>> penalisation(cov, "power", 1.0, exponent=0.5, level=2.0).tolist()  # eigenvalues ≥ 1
    [[1.0, 0.0], [0.0, 2.0]]
    """
    check_choice("law", law, LAWS)
    p = FIXED_EXPONENTS.get(law, DEFAULT_POWER_EXPONENT if exponent is None else exponent)
    cov = np.asarray(cov, dtype=float)
    lam, v = np.linalg.eigh(0.5 * (cov + cov.T))
    lam_f = np.minimum(np.maximum(lam, min_dispersion), max_dispersion)
    d = law_weight(lam_f, law, p, level)
    qy = (v * d) @ v.T
    return 0.5 * (qy + qy.T)
