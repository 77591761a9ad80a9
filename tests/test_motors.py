"""The wheel motors' speed–torque line (slipctl.motors)."""

from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from slipctl.motors import drive_torque_limit, rate_on_torque_line


def test_torque_line_hand_cases():
    # The test bed's motors: 1.5 N·m at rest, none at 3 rad/s; 1.05 N·m at 0.9 rad/s.
    assert_allclose(drive_torque_limit([0.0, 0.9, -0.9, 3.0, 4.0], 1.5, 3.0),
                    [1.5, 1.05, 1.05, 0.0, 0.0], rtol=1e-15)
    assert_allclose(drive_torque_limit([0.0, 2.0], 1.5, 0.0), [1.5, 1.5])
    # 0.9 N·m is delivered at 3 (1 - 0.9/1.5) = 1.2 rad/s; beyond the stall torque, at rest.
    assert_allclose(rate_on_torque_line([0.9, 1.5, 2.0, -0.5], 1.5, 3.0), [1.2, 0.0, 0.0, 3.0],
                    rtol=1e-15)


@given(st.floats(0.0, 3.0), st.floats(0.1, 5.0), st.floats(0.5, 10.0))
def test_the_rate_on_the_line_inverts_the_limit(omega, stall, no_load):
    omega = min(omega, no_load)
    t = drive_torque_limit(omega, stall, no_load)
    assert_allclose(rate_on_torque_line(t, stall, no_load), omega, atol=1e-12 * no_load)
