"""Richardson–Lucy scattering compensation on amplitude and complex ToF signals (issue 5); the kernels' RL
against this reference: tests/test_tof_parity.py."""

import numpy as np
import pytest
from _util import F_MOD, requires_data, rl_scene

from lfkernels.tof import deconvolution as dc


def rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_phase_range_round_trip():
    rho = np.array([0.1, 2.0, 7.0])
    assert np.allclose(dc.phase_to_range(dc.range_to_phase(rho, F_MOD), F_MOD), rho)
    assert np.isclose(dc.phase_to_range(2 * np.pi - 1e-12, F_MOD), dc.SPEED_OF_LIGHT / (2 * F_MOD))


def test_complex_rl_halves_the_range_error_of_a_scattered_scene():
    c, rho, f = rl_scene()
    psf = dc.scattering_psf(0.7, 10.0, 0.3)
    g = dc.blur(f, psf)
    before = rmse(dc.amplitude_range(g, F_MOD)[1], rho)
    after = rmse(dc.amplitude_range(dc.richardson_lucy(g, psf, 30), F_MOD)[1], rho)
    assert before > 0.3                        # metres: scattering is a real problem here (0.56 m)
    assert after < 0.5 * before, (before, after)   # measured 0.20 m at 30 iterations, 0.10 m at 100


def test_amplitude_rl_sharpens_and_conserves_flux():
    c, _, _ = rl_scene()
    psf = dc.gaussian_psf(1.5)
    g = dc.blur(c.A0, psf)
    f = dc.richardson_lucy(g, psf, 40)
    assert np.all(f >= 0)
    assert rmse(f, c.A0) < 0.6 * rmse(g, c.A0)      # measured 0.54 (edges of the 14x brighter object)
    assert abs(f.sum() / g.sum() - 1) < 0.02


def test_radial_psf_beats_an_invariant_approximation():
    c, rho, f = rl_scene()
    centre = (c.K[0, 2], c.K[1, 2])
    rp = dc.RadialPSF([dc.scattering_psf(0.7, 10, 0.1), dc.scattering_psf(0.7, 10, 0.4)], [0.0, 100.0], centre)
    assert np.allclose(rp.weights(c.A0.shape).sum(axis=0), 1.0)
    g = dc.blur(f, rp)
    before = rmse(dc.amplitude_range(g, F_MOD)[1], rho)
    exact = rmse(dc.amplitude_range(dc.richardson_lucy(g, rp, 30), F_MOD)[1], rho)
    approx = rmse(dc.amplitude_range(dc.richardson_lucy(g, dc.scattering_psf(0.7, 10, 0.3), 30), F_MOD)[1], rho)
    assert exact < 0.5 * before and exact < approx   # measured 0.18 m vs 0.30 m (before 0.49 m)


def test_identity_psf_is_a_no_op_and_bad_input_is_refused():
    g = np.random.default_rng(0).uniform(0.1, 1.0, (16, 20))
    assert np.allclose(dc.richardson_lucy(g, np.ones((1, 1)), 5), g)
    with pytest.raises(ValueError, match="non-negative"):
        dc.richardson_lucy(g - 0.5, dc.gaussian_psf(1.0), 5)
    with pytest.raises(ValueError, match="psf"):
        dc.richardson_lucy(g, np.ones((2, 2)), 5)
    with pytest.raises(ValueError, match="offset"):
        dc.richardson_lucy(g * np.exp(1j), dc.gaussian_psf(1.0), 5, offset=0.1)


def test_azure_kinect_ir_deconvolution_runs_on_real_data():
    from lfkernels.tof import io

    cap = io.load_azure_kinect_npz(requires_data("tof", "azure_kinect", "capture0.npz"))
    assert cap.depth.shape == cap.amplitude.shape == (576, 640)
    assert np.nanmax(cap.depth) < 10 and np.nanmin(cap.depth) > 0
    A = cap.amplitude[200:328, 256:384]
    f = dc.richardson_lucy(A, dc.scattering_psf(0.7, 8.0, 0.1), 10)
    assert np.all(np.isfinite(f)) and np.all(f >= 0)
    assert abs(f.sum() / A.sum() - 1) < 0.05


def test_unknown_deconvolution_backend_named():
    with pytest.raises(ValueError, match="backend"):
        dc.richardson_lucy(np.ones((8, 8)), dc.gaussian_psf(1.0), 2, backend="vulkan")
