"""Cho et al.'s orthogonal parabolic pair: the designer, the two-frame capture, joint deconvolution and T10."""

import json
import math

import numpy as np
import pytest
import scipy.fft

from lensmotion import designers, invariance2d, multiframe, restoration, units
from lensmotion.capture import DEFAULT_FULL_SCALE_PHOTONS_PER_S, capture, lens_path_from_program
from lensmotion.cli import main
from lensmotion.program import ActuatorLimits, MotionProgram, ProgramError
from lensmotion.psf import program_psf
from lensmotion.scenes import Layer, Scene, led_scene

OPTICS = units.Optics()
G = OPTICS.px_per_position


def _ring(speed, count=145):
    angles = np.linspace(0, 2 * np.pi, count)
    return speed * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _end_speeds_px_per_s(program):
    velocities = invariance2d.path_image_velocities_px_per_s(program, optics=OPTICS)
    return np.linalg.norm(velocities[[0, -1]], axis=1)


def test_the_pair_is_x_then_y_each_half_the_exposure_each_sweeping_sqrt2_s():
    speed = 1200.0
    program_x, program_y = designers.orthogonal_pair(0.3, speed, 20, optics=OPTICS)
    assert program_x.exposure_s == program_y.exposure_s == pytest.approx(0.15)
    assert program_x.design["axis"] == "x" and program_y.design["axis"] == "y"
    assert np.ptp(program_x.waypoint_positions[:, 1]) == 0 and np.ptp(program_y.waypoint_positions[:, 0]) == 0
    for program in (program_x, program_y):
        ends = _end_speeds_px_per_s(program)
        assert ends.min() == pytest.approx(math.sqrt(2) * speed, rel=1e-9), "the slower end reaches sqrt(2) S"
        assert ends.max() < 1.02 * math.sqrt(2) * speed, "tick snapping leaves the other end a little faster"
        assert program.design["pair"]["total_exposure_s"] == 0.3 and program.design["pair"]["speed_px_per_s"] == speed
    assert [p.design["pair"]["frame"] for p in (program_x, program_y)] == [0, 1]
    assert program_x.design["displacement_positions"] == program_y.design["displacement_positions"]


def test_the_pair_covers_every_direction_up_to_s_and_no_further():
    speed = 1000.0
    pair = designers.orthogonal_pair(0.2, speed, 20, optics=OPTICS)
    assert np.all(invariance2d.stationary_coverage(list(pair), _ring(0.995 * speed), optics=OPTICS) == 1.0)
    diagonal = 1.01 * speed * np.array([[1.0, 1.0]]) / math.sqrt(2)
    assert invariance2d.stationary_coverage(list(pair), diagonal, optics=OPTICS)[0] < 1.0
    joint = multiframe.joint_invariant_speed(list(pair), optics=OPTICS)
    assert joint.speed_px_per_s == pytest.approx(speed, rel=1e-6)
    assert joint.speed_m_per_s == pytest.approx(float(OPTICS.px_per_s_to_object_velocity(speed)), rel=1e-6)
    assert joint.worst_velocity_direction_deg in (45.0, 135.0)
    assert joint.single_frame_speeds_px_per_s == (0.0, 0.0), "one frame alone reverses along one axis only"
    short = [designers.parabolic(0.1, p.design["displacement_positions"] / math.sqrt(2), 20, axis=p.design["axis"])
             for p in pair]
    assert multiframe.joint_invariant_speed(short, optics=OPTICS).speed_px_per_s == pytest.approx(
        speed / math.sqrt(2), rel=0.02), "sweeps of S cover only S / sqrt(2) on the diagonals"


def test_joint_invariant_speed_of_one_circle_is_its_inscribed_speed():
    program = designers.circle(0.4, 500.0, n_vertices=40)
    region = invariance2d.invariant_region(program, optics=OPTICS)
    joint = multiframe.joint_invariant_speed(program, optics=OPTICS, n_directions=1440)
    assert joint.speed_px_per_s == pytest.approx(region.inscribed_speed_px_per_s, rel=2e-3)


@pytest.mark.parametrize("arguments, message", [
    ((0.301, 1000.0, 20), "odd number"),
    ((0.3, 0.0, 20), "speed_px_per_s must be a positive"),
    ((0.3, float("nan"), 20), "speed_px_per_s must be a positive"),
    ((0.3, 1000.0, 1), "n_segments must be an integer >= 2"),
    ((0.3, 1000.0, 20.0), "n_segments must be an integer >= 2"),
    ((0.3005, 1000.0, 20), "whole number"),
    ((-0.3, 1000.0, 20), "exposure_s must be a positive"),
    ((0.3, 40000.0, 20), "safe window"),
    ((0.02, 1000.0, 20), "do not fit"),
])
def test_the_designer_refuses_bad_inputs_clearly(arguments, message):
    with pytest.raises(ProgramError, match=message):
        designers.orthogonal_pair(*arguments, optics=OPTICS)


def test_the_designer_checks_the_actuator_limits():
    with pytest.raises(ProgramError, match="actuator limit"):
        designers.orthogonal_pair(0.3, 1500.0, 20, optics=OPTICS, limits=ActuatorLimits(max_speed_positions_per_s=5e3))


def test_pair_programs_round_trip_through_files(tmp_path):
    for index, program in enumerate(designers.orthogonal_pair(0.3, 800.0, 16, optics=OPTICS)):
        path = tmp_path / f"p{index}.json"
        program.save(path)
        loaded = MotionProgram.load(path)
        assert loaded == program and loaded.design["pair"] == program.design["pair"]


def test_the_second_frame_sees_moving_layers_where_they_are_after_the_first():
    exposure_s, velocity = 0.1, (100.0, -50.0)  # 10 px and -5 px per exposure: whole pixels
    scene = led_scene((64, 128), velocity_px_per_s=velocity, start_rc=(32.0, 40.0))
    holds = (designers.hold(exposure_s), designers.hold(exposure_s))
    sequence = multiframe.capture_sequence(scene, holds, gap_s=0.02, noise=False, rng=1, optics=OPTICS)
    assert sequence.start_times_s == pytest.approx((0.0, 0.12))
    for frame, start_s in zip(sequence.frames, sequence.start_times_s):
        dx, dy = frame.kernels["led"].shift_px
        assert (dx, dy) == pytest.approx((velocity[0] * (start_s + exposure_s / 2),
                                          velocity[1] * (start_s + exposure_s / 2)), abs=0.05)
        assert frame.kernels["background"].shift_px == pytest.approx((0.0, 0.0), abs=1e-9)
    shift_rc = (round(velocity[1] * 0.12), round(velocity[0] * 0.12))
    layer = scene.layers[0]
    moved = Scene(scene.background, (Layer(np.roll(layer.image, shift_rc, axis=(0, 1)),
                                           np.roll(layer.alpha, shift_rc, axis=(0, 1)), velocity, "led"),))
    direct = capture(moved, lens_path_from_program(holds[1]), optics=OPTICS, noise=False, rng=1)
    np.testing.assert_allclose(sequence.frames[1].irradiance, direct.irradiance, atol=1e-5)
    assert not np.allclose(sequence.frames[0].irradiance, direct.irradiance, atol=1e-3)


def test_each_frame_collects_its_own_exposure_and_its_own_noise():
    pair = designers.orthogonal_pair(0.1, 300.0, 10, optics=OPTICS)
    scene = led_scene((48, 96), velocity_px_per_s=(60.0, 20.0))
    first = multiframe.capture_sequence(scene, pair, rng=7, optics=OPTICS)
    again = multiframe.capture_sequence(scene, pair, rng=7, optics=OPTICS)
    assert [f.photons_per_unit for f in first.frames] == pytest.approx([DEFAULT_FULL_SCALE_PHOTONS_PER_S * 0.05] * 2)
    assert all(np.array_equal(a.dn, b.dn) for a, b in zip(first.frames, again.frames)), "a seed repeats the pair"
    noise = [f.dn.astype(float) - f.expected_dn for f in first.frames]
    assert abs(np.corrcoef(noise[0].ravel(), noise[1].ravel())[0, 1]) < 0.1, "the frames' noise is independent"
    assert first.kernels()[0].kernel.shape[0] == 1 and first.kernels()[1].kernel.shape[1] == 1
    with pytest.raises(ValueError, match="gap_s"):
        multiframe.capture_sequence(scene, pair, gap_s=-0.01, rng=1)


def _test_image(size=80):
    from skimage import data
    from skimage.transform import resize

    return resize(data.camera()[100:356, 150:406] / 255.0, (size, size), anti_aliasing=True) * 0.8 + 0.1


def test_one_frame_richardson_lucy_is_the_single_frame_solve(rng):
    image = rng.random((40, 52)) + 0.2
    for shape in ((5, 9), (6, 4), (1, 11)):
        psf = rng.random(shape)
        joint = multiframe.multiframe_richardson_lucy([image], [psf], 12)
        np.testing.assert_allclose(joint, restoration.richardson_lucy_reference(image, psf, 12), rtol=1e-10)
        np.testing.assert_allclose(joint, restoration.richardson_lucy(image, psf, 12, boundary="valid"), rtol=1e-10)
        periodic = multiframe.multiframe_richardson_lucy([image], [psf], 12, boundary="periodic")
        np.testing.assert_allclose(periodic, restoration.richardson_lucy(image, psf, 12, boundary="periodic"),
                                   rtol=1e-10)


def test_one_frame_wiener_is_the_closed_form(rng):
    image = rng.random((40, 52))
    psf = rng.random((5, 7))
    kernel = psf / psf.sum()
    grid = np.zeros(image.shape)
    grid[:5, :7] = kernel
    transfer = np.fft.fft2(np.roll(grid, (-2, -3), axis=(0, 1)))
    closed = np.real(np.fft.ifft2(np.conj(transfer) * np.fft.fft2(image) / (np.abs(transfer) ** 2 + 0.03)))
    np.testing.assert_allclose(multiframe.multiframe_wiener([image], [psf], 0.03, boundary="periodic"), closed,
                               atol=1e-12)
    for boundary in ("periodic", "reflect"):
        np.testing.assert_allclose(multiframe.multiframe_wiener([image], [psf], 0.03, boundary=boundary),
                                   restoration.wiener(image, psf, 0.03, boundary=boundary), atol=1e-12)


def _psnr(estimate, truth, margin):
    core = (slice(margin, -margin), slice(margin, -margin))
    return 10 * np.log10(1.0 / np.mean((estimate[core] - truth[core]) ** 2))


def _blur_periodic(image, kernel):
    grid = np.zeros(image.shape)
    grid[:kernel.shape[0], :kernel.shape[1]] = kernel
    grid = np.roll(grid, (-((kernel.shape[0] - 1) // 2), -((kernel.shape[1] - 1) // 2)), axis=(0, 1))
    return np.real(scipy.fft.ifft2(scipy.fft.fft2(grid) * scipy.fft.fft2(image)))


def test_the_joint_solve_of_the_orthogonal_pair_beats_either_frame_alone(rng):
    truth = _test_image()
    pair = designers.orthogonal_pair(0.2, 400.0, 20, optics=OPTICS)
    kernels = [program_psf(p, optics=OPTICS).centred() for p in pair]
    assert kernels[0].shape[0] == 1 and kernels[1].shape[1] == 1
    frames = [_blur_periodic(truth, k) + rng.normal(0, 0.01, truth.shape) for k in kernels]
    margin = 4
    joint_rl = _psnr(multiframe.multiframe_richardson_lucy(frames, kernels, 30, boundary="periodic"), truth, margin)
    joint_w = _psnr(multiframe.multiframe_wiener(frames, kernels, 0.01, boundary="periodic"), truth, margin)
    for frame, kernel in zip(frames, kernels):
        alone_rl = _psnr(multiframe.multiframe_richardson_lucy([frame], [kernel], 30, boundary="periodic"), truth,
                         margin)
        alone_w = _psnr(multiframe.multiframe_wiener([frame], [kernel], 0.01, boundary="periodic"), truth, margin)
        assert joint_rl > alone_rl + 1.0 and joint_w > alone_w + 1.0


def test_the_joint_spectrum_has_no_zeros_where_each_frame_has_them(rng):
    boxes = [np.ones((1, 8)) / 8, np.ones((1, 9)) / 9]
    shape = (8, 72)
    each = [multiframe.joint_transfer_power([box], shape) for box in boxes]
    joint = multiframe.joint_transfer_power(boxes, shape)
    np.testing.assert_allclose(joint, each[0] + each[1])
    assert joint[0, 0] == pytest.approx(2.0)
    for alone in each:
        zeros = alone < 1e-20
        assert zeros.sum() >= 8 and joint[zeros].min() > 1e-3
    assert joint.min() > 1e-3
    truth = rng.random(shape)
    frames = [_blur_periodic(truth, box) for box in boxes]
    joint_error = np.abs(multiframe.multiframe_wiener(frames, boxes, 1e-8, boundary="periodic") - truth).max()
    alone_error = np.abs(multiframe.multiframe_wiener(frames[:1], boxes[:1], 1e-8, boundary="periodic") - truth).max()
    assert joint_error < 1e-4 < 0.01 < alone_error, "the pair inverts what one box's zeros destroy"
    pair = designers.orthogonal_pair(0.2, 400.0, 20, optics=OPTICS)
    parabolas = [program_psf(p, optics=OPTICS) for p in pair]
    power = multiframe.joint_transfer_power(parabolas, (64, 64))
    axis = multiframe.joint_transfer_power(parabolas[:1], (64, 64))[0, :]
    assert power[0, :].min() > 1.0 - 1e-9 > axis.min() + 0.5, "along x the y frame passes what the x frame attenuates"
    assert power.min() > 0.005


def test_joint_power_spectrum_ratio_of_one_program_matches_its_sampled_path():
    program = designers.parabolic(0.15, 400, 20)
    frequencies = np.array([[0.1, 0.0], [0.3, 0.1], [0.45, 0.0], [0.0, 0.2]])
    exact = multiframe.joint_power_spectrum_ratio(program, (300.0, 50.0), frequencies, speed_px_per_s=1500.0,
                                                  optics=OPTICS)
    path = lens_path_from_program(program, rate_hz=200_000)
    np.testing.assert_allclose(multiframe.joint_power_spectrum_ratio([path], (300.0, 50.0), frequencies,
                                                                     speed_px_per_s=1500.0, optics=OPTICS), exact,
                               rtol=1e-4)
    two = multiframe.joint_power_spectrum_ratio([program, program], (300.0, 50.0), frequencies,
                                                speed_px_per_s=1500.0, optics=OPTICS)
    np.testing.assert_allclose(two, exact, rtol=1e-12)  # two halves of light 1/2 each over twice the time


def test_t10_the_pair_keeps_two_to_the_minus_1_5_of_the_bound_at_axis_aligned_frequencies():
    speed = 1500.0
    pair = designers.orthogonal_pair(0.3, speed, 75, optics=OPTICS)
    radii = np.linspace(0.15, 0.45, 300)
    for unit in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
        averaged = [multiframe.joint_power_spectrum_ratio(list(pair), fraction * speed * unit, radii[:, None] * unit,
                                                          speed_px_per_s=speed, optics=OPTICS).mean()
                    for fraction in np.linspace(-1, 1, 21) if abs(fraction) > 0.15]
        assert min(averaged) == pytest.approx(2 ** -1.5, rel=0.05)
        assert max(averaged) < 0.40, "the other frame adds only its sinc's tail"
    diagonal = np.array([1.0, 1.0]) / math.sqrt(2)
    still = multiframe.joint_power_spectrum_ratio(list(pair), (0.0, 0.0), radii[:, None] * diagonal,
                                                  speed_px_per_s=speed, optics=OPTICS).mean()
    assert still == pytest.approx(1.0, rel=0.1), "at 45 degrees both frames contribute"
    slow = designers.orthogonal_pair(0.3, speed / 2, 75, optics=OPTICS)  # sweeps 0.71 S
    moving = multiframe.joint_power_spectrum_ratio(list(slow), (0.9 * speed, 0.0), radii[:, None] * np.array([1, 0]),
                                                   speed_px_per_s=speed, optics=OPTICS).mean()
    assert moving < 0.2, "sweeps that do not reach the object's speed leave no stationary point"


def test_design_orthogonal_prints_both_frames_and_the_range(tmp_path, capsys):
    prefix = tmp_path / "pair.json"
    assert main(["design", "orthogonal", "--speed-m-per-s", "0.2", "--exposure-s", "0.3", "--segments", "16",
                 "--save", str(prefix), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    speed = float(OPTICS.object_velocity_to_px_per_s(0.2))
    assert data["speed_px_per_s"] == pytest.approx(speed) and data["speed_m_per_s"] == pytest.approx(0.2)
    assert data["pair_invariance"]["speed_px_per_s"] == pytest.approx(speed, rel=1e-6)
    assert [frame["axis"] for frame in data["frames"]] == ["x", "y"]
    assert all(frame["exposure_s"] == pytest.approx(0.15) for frame in data["frames"])
    saved = [tmp_path / "pair_x.json", tmp_path / "pair_y.json"]
    assert data["saved"] == [str(path) for path in saved]
    expected = designers.orthogonal_pair(0.3, speed, 16, optics=OPTICS)
    assert [MotionProgram.load(path) for path in saved] == list(expected)
    assert main(["design", "orthogonal", "--speed-px-per-s", str(speed), "--segments", "16", "--commands"]) == 0
    out = capsys.readouterr().out
    assert "x frame (first exposure)" in out and "y frame (second exposure)" in out
    assert "pair invariance range" in out and "0.200 m/s" in out and out.count("firmware commands") == 2
    assert main(["design", "orthogonal", "--speed-px-per-s", "1000", "--exposure-s", "0.301"]) == 2
    assert "odd number" in capsys.readouterr().err


def test_cho2010_is_registered():
    from lensmotion.reproduce.registry import EXPERIMENTS

    assert EXPERIMENTS["cho2010"][0] == "cho2010"


@pytest.mark.native
def test_cho2010_quick_rows_are_labelled_and_t10_holds_on_the_commanded_path(quick):
    result = quick("cho2010")
    assert result.comparisons and all(c.basis in ("prediction", "by_construction") for c in result.comparisons)
    t10 = [c for c in result.comparisons if c.quantity.startswith("T10: worst")]
    assert len(t10) == 1 and t10[0].agrees and abs(t10[0].lensmotion - 2 ** -1.5) < 0.1 * 2 ** -1.5
    rows = {c.quantity.split(":")[0] for c in result.comparisons}
    assert {"one static PSF pair for all", "own-motion kernels"} <= rows
    assert len(result.figures) == 2 and len(result.summary) >= 4


def test_design_orthogonal_plots_keep_the_asked_format(tmp_path):
    from lensmotion.cli import main

    assert main(["design", "orthogonal", "--speed-px-per-s", "300", "--plot", str(tmp_path / "pair.svg")]) == 0
    assert (tmp_path / "pair_x.svg").read_text().lstrip().startswith("<?xml")
    assert (tmp_path / "pair_y.svg").is_file() and not list(tmp_path.glob("*.png"))
