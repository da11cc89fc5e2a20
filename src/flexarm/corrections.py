"""Per-sample corrections of a run's references: an input of a run, learnt by ILC.

A run's controller tracks the motor reference ``qm_ref`` and adds the feed-forward torque
``tau_ffw`` (docs/model.md sections 7 and 8). :class:`Corrections` are added to both, sample
by sample, before the loop runs::

    c = flexarm.Corrections(qm_ref=dqm, tau_ffw=dtau)        # each (n, 2), or None for zeros
    ds = flexarm.simulate(sc, corrections=c)

The controller (the compiled PID, or any :mod:`flexarm.controllers` controller through its
context) then sees ``qm_ref + c.qm_ref`` and ``tau_ffw + c.tau_ffw``. The dataset keeps the
planned references under their usual names (``qm_ref``, ``tau_ffw``: what the feed-forward
computed from the path, so estimators and plots read them as always) and records the
corrections beside them as ``qm_ref_correction`` and ``tau_ffw_correction``; the commanded
reference is their sum. :func:`flexarm.ilc` learns corrections over repeated runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import ParameterError
from .parameters import real_values

__all__ = ["Corrections", "CORRECTION_SIGNALS"]

#: Dataset variables of a corrected run: name -> (the corrected signal, unit, description).
CORRECTION_SIGNALS: dict[str, tuple[str, str, str]] = {
    "qm_ref_correction": ("qm_ref", "rad", "correction added to the motor reference (ILC), motor side"),
    "tau_ffw_correction": ("tau_ffw", "N m", "correction added to the feed-forward torque (ILC)"),
}


def _array(name: str, value: ArrayLike) -> np.ndarray:
    try:
        a = np.array(real_values(value), copy=True)  # real numbers only, never converted strings or booleans
    except TypeError as exc:
        raise ParameterError(f"Corrections.{name}: must be an array of real numbers, shape (n, 2); got {exc}") from None
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
        raise ParameterError(f"Corrections.{name} has shape {a.shape}: must be (n, 2), one row per sample")
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.argmax(bad.any(axis=1)))
        raise ParameterError(f"Corrections.{name} is not finite at sample {k}")
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Corrections:
    """Corrections of the motor reference and the feed-forward torque, one row per sample.

    Arrays are stored as read-only float copies; a field given as ``None`` is zero.

    Attributes
    ----------
    qm_ref : ndarray, shape (n, 2)
        Added to the motor reference [rad, motor side].
    tau_ffw : ndarray, shape (n, 2)
        Added to the feed-forward torque [N m, motor side].

    Raises
    ------
    ParameterError
        Neither given, a shape other than (n, 2), the two of different lengths, or a value
        that is not finite (the message names the field and the sample).
    """

    qm_ref: np.ndarray | None = None
    tau_ffw: np.ndarray | None = None

    def __post_init__(self) -> None:
        given = {name: getattr(self, name) for name in ("qm_ref", "tau_ffw") if getattr(self, name) is not None}
        if not given:
            raise ParameterError("Corrections: give qm_ref, tau_ffw or both (arrays of shape (n, 2))")
        arrays = {name: _array(name, value) for name, value in given.items()}
        shapes = {a.shape for a in arrays.values()}
        if len(shapes) > 1:
            raise ParameterError(
                f"Corrections: qm_ref has shape {arrays['qm_ref'].shape} but tau_ffw "
                f"{arrays['tau_ffw'].shape}: both must be (n, 2)"
            )
        zero = np.zeros(shapes.pop())
        zero.flags.writeable = False
        for name in ("qm_ref", "tau_ffw"):
            object.__setattr__(self, name, arrays.get(name, zero))

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.qm_ref.shape[0]

    @classmethod
    def zeros(cls, n: int) -> Corrections:
        """No correction over ``n`` samples."""
        return cls(qm_ref=np.zeros((n, 2)), tau_ffw=np.zeros((n, 2)))

    def check(self, n: int, where: str) -> None:
        """Refuse corrections whose length differs from the run's ``n`` samples (``where`` names the run)."""
        if self.n != n:
            raise ParameterError(f"corrections have {self.n} samples but {where} has {n}")
