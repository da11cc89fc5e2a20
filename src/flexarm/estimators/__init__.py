"""Tool-position estimators and the harness that scores them against the simulated truth.

An estimator is any callable ``f(inp: EstimatorInput) -> Estimate``. Its input carries only
what the robot's controller knows: the measurements (motor angles, accelerometer), the torques
it commanded, the reference it planned (path, motor reference, feed-forward), the
feed-forward's model of the robot (with the scenario's model errors, not the true robot), the
nominal noise levels and the nominal accelerometer model. It has no field for a true signal
(``P``, ``qa``, ``qa_dot``, ``qa_ddot``, ``qm``, ``u_m``, ``acc``) or the true robot, so an
estimator cannot see them::

    import flexarm
    from flexarm import estimators

    sc = flexarm.scenario("sim1", "A")
    ds = flexarm.simulate(sc)
    est = estimators.ESTIMATORS["rts-cal"](estimators.estimator_input(ds, sc))
    rows = estimators.score(seeds=range(5))   # the default estimators on sim1-sim5 x A-D

Built-in estimators (:data:`ESTIMATORS`; docs/estimators.md gives each one's model and settings):

``motor``
    Rigid joints, ``qa = qm_meas / eta``.
``motor-deflection``
    ``qa = qm_meas / eta + (qa_ref - qm_ref / eta)``: the motor angles plus the deflection the
    feed-forward planned (with the gear damping). The strongest baseline.
``motor-quasi-static``
    The motor angles plus the undamped quasi-static deflection ``tau_s^{-1}(-tau_arm)``.
``ekf``, ``ekf-bias``
    Extended Kalman filters on the controller's model, fusing motor angles and accelerometer;
    ``ekf-bias`` with a nearly constant accelerometer offset. No covariance.
``ekf-cal``, ``rts-cal``
    The calibrating filter (causal) and its Rauch-Tung-Striebel smoother (offline): they also
    learn the accelerometer's offset (a drift that may drift) and mounting, the resolver ripple
    and a motor-torque disturbance. With the tcp covariance.
``ekf-fit``, ``rts-fit``
    The same on a model fitted to the record by maximum likelihood (stiffness and friction per
    joint; damping and masses, then the spring's and the friction's shape, where the record asks
    for them): the learners. With the tcp covariance, the fit's uncertainty included.

:func:`score` runs scenarios, paths and seeds, applies estimators and returns one row per
(estimator, scenario, path, seed) with the tcp RMSE and maximum error and, for estimates with a
covariance, the mean NEES and the 95 % coverage (:func:`tcp_scores`).

Modules: :mod:`~flexarm.estimators.interface` (input, estimate, checks),
:mod:`~flexarm.estimators.baselines`, :mod:`~flexarm.estimators.kalman` (filters, smoother),
:mod:`~flexarm.estimators.learners` (the model fit), :mod:`~flexarm.estimators.registry`,
:mod:`~flexarm.estimators.scoring`.
"""

from __future__ import annotations

from . import baselines, interface, kalman, learners, registry, scoring
from .baselines import *  # noqa: F403 (each module's curated __all__)
from .interface import *  # noqa: F403
from .kalman import *  # noqa: F403
from .learners import *  # noqa: F403
from .registry import *  # noqa: F403
from .scoring import *  # noqa: F403

__all__ = [*interface.__all__, *baselines.__all__, *kalman.__all__, *learners.__all__, *registry.__all__,
           *scoring.__all__]
