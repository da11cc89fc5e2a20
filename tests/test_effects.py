"""Model errors (docs/model.md section 5): per joint and per link mass, and their batch draws."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm.effects import MODEL_ERROR_FIELDS, ModelError
from flexarm.errors import ParameterError
from flexarm.parameters import RobotParameters

P0 = RobotParameters.nominal()


def test_one_number_is_both_joints_a_pair_is_per_joint():
    both = ModelError(k_low=0.2, m=0.1).apply(P0)
    assert both.k_low == (P0.k_low[0] * 1.2, P0.k_low[1] * 1.2)
    assert both.m == (P0.m[0] * 1.1, P0.m[1] * 1.1)
    per = ModelError(k_low=(0.2, -0.1), m=(0.0, 0.25), f_c=[0.5, 0.0]).apply(P0)
    assert per.k_low == (P0.k_low[0] * 1.2, P0.k_low[1] * 0.9)
    assert per.m == (P0.m[0], P0.m[1] * 1.25)  # m1 and m2 separately
    assert per.f_c == (P0.f_c[0] * 1.5, P0.f_c[1])
    for name in ("k_high", "d", "psi", "f_d", "mu_k", "beta", "alpha", "xi", "j", "l"):
        assert getattr(per, name) == getattr(P0, name), name
    assert ModelError(k_low=(0.2, 0.2)).apply(P0) == ModelError(k_low=0.2).apply(P0)
    assert ModelError(k_low=[0.2, 0.1]).k_low == (0.2, 0.1)  # stored as a tuple of floats
    assert ModelError().apply(P0) is P0 and ModelError(m=(0.0, 0.0)).is_zero()
    assert not ModelError(m=(0.0, 0.1)).is_zero()


@pytest.mark.parametrize("value", [(0.2,), (0.1, 0.2, 0.3), "0.2", True, (0.1, True), (0.1, "a"), None])
def test_malformed_model_error_refused(value):
    with pytest.raises(ParameterError, match=r"ModelError\.k_low .*one number \(both joints\) or a pair"):
        ModelError(k_low=value)


@pytest.mark.parametrize("value", [-1.0, (0.1, -1.0), (float("nan"), 0.0), float("inf")])
def test_model_error_out_of_range_refused(value):
    with pytest.raises(ParameterError, match=r"ModelError\.m .*must be (> -1|finite)"):
        ModelError(m=value)


def test_draws_one_number_ranges_as_before():
    """A one-number range draws one error for both joints, from the first ten uniforms of the
    stream (the draws studies made before pairs existed); a pair draws the joints separately."""
    ranges = ModelError(k_low=0.2, f_c=0.5, m=(0.1, 0.3))
    drawn = ranges.draw(np.random.default_rng(42))
    u = np.random.default_rng(42).uniform(-1.0, 1.0, size=20)
    i = {n: MODEL_ERROR_FIELDS.index(n) for n in ("k_low", "f_c", "m")}
    assert drawn.k_low == 0.2 * u[i["k_low"]] and drawn.f_c == 0.5 * u[i["f_c"]]
    assert drawn.m == (0.1 * u[i["m"]], 0.3 * u[10 + i["m"]])
    assert drawn.d == 0.0 and drawn.k_high == 0.0  # no range, no error
    assert drawn == ranges.draw(np.random.default_rng(42))  # same stream, same draw


@settings(max_examples=40, deadline=None)
@given(
    r1=st.floats(0.0, 0.9), r2=st.floats(0.0, 0.9), seed=st.integers(0, 2**32 - 1), pair=st.booleans()
)
def test_draws_stay_within_their_ranges(r1, r2, seed, pair):
    ranges = ModelError(**{n: ((r1, r2) if pair else r1) for n in MODEL_ERROR_FIELDS})
    drawn = ranges.draw(np.random.default_rng(seed))
    for n in MODEL_ERROR_FIELDS:
        v = getattr(drawn, n)
        if pair:
            assert isinstance(v, tuple) and abs(v[0]) <= r1 and abs(v[1]) <= r2
        else:
            assert isinstance(v, float) and abs(v) <= r1


def test_mass_errors_reach_the_feed_forward_per_link():
    """Through a scenario, not ModelError.apply: at rest the feed-forward torque is the gravity
    load, linear in the masses; joint 2 carries link 2 alone (x 1.25 with m2 + 25 %, unchanged
    with m1 + 25 %), joint 1 both, so that the two errors add."""
    from flexarm import scenario, simulation

    def rest_torque(m):  # noqa: ANN001, ANN202
        prep = simulation.prepare(scenario("ideal", "A", model_error=None if m is None else ModelError(m=m)))
        return prep.ff.tau_ffw[0]

    base, m2, m1, both = (rest_torque(m) for m in (None, (0.0, 0.25), (0.25, 0.0), 0.25))
    np.testing.assert_allclose(m2[1], 1.25 * base[1], rtol=1e-12)
    np.testing.assert_allclose(m1[1], base[1], rtol=1e-12)
    assert abs(m1[0] - base[0]) > 0.01 * abs(base[0]) and abs(m2[0] - base[0]) > 0.01 * abs(base[0])
    np.testing.assert_allclose(both, 1.25 * base, rtol=1e-12)
    np.testing.assert_allclose(both[0] - base[0], (m1[0] - base[0]) + (m2[0] - base[0]), rtol=1e-10)
