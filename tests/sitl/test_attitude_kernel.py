"""The compiled 400 Hz attitude/rate/mixer kernel is bit-identical to the same arithmetic run by CPython."""

import numpy as np

from sitl.attitude import N_GAINS, rate_mix, rate_mix_py


def test_compiled_kernel_is_bit_identical_to_python():
    rng = np.random.default_rng(18)
    n_diff = 0
    for i in range(3000):
        g = rng.uniform(0.0, 8.0, N_GAINS)
        s0 = rng.uniform(-0.3, 0.3, 7)
        x = rng.uniform(-1.0, 1.0, 9) * np.array([0.8, 0.8, 3.2, 4, 4, 4, 1.2, 1.2, 3.2])
        use_rate = bool(i % 3 == 0)
        args = (0.0025, *x[:6].tolist(), float(x[6]), float(x[7]), 0.52, float(x[8]) * 0.3, use_rate,
                float(rng.uniform(-4, 4)), float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.3, 1.0)))
        s_py, s_nb = s0.copy(), s0.copy()
        want = rate_mix_py(*args, g, s_py)
        got = rate_mix(*args, g, s_nb)
        assert got == tuple(float(v) for v in want), (i, got, want)  # == on floats: every bit
        assert s_nb.tobytes() == s_py.tobytes(), i
        n_diff += want != rate_mix_py(*args, g, s0.copy()[::-1].copy())
    assert n_diff > 2000  # the inputs exercise the arithmetic (the state matters)


def test_integrator_reset_through_property():
    from sitl.attitude import AttitudeControl

    a = AttitudeControl()
    a._att_init()
    a._att_state[:] = 0.1
    a.ir = [0.0, 0.0, 0.0]
    assert a.ir.tolist() == [0.0, 0.0, 0.0] and a._att_state[3:].tolist() == [0.1] * 4
