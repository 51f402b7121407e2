"""Training augmentation: perturbed copies of keyframes, and the sample cache's augmented traverses."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.events import EventFrame
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, load_model_config
from fe_fusion_vpr_ros.pipeline import Keyframe, PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference, RecordingOptions
from fe_fusion_vpr_ros.testing.training_inputs import TINY
from fe_fusion_vpr_ros.training import TrainingError
from fe_fusion_vpr_ros.training.augment import Augmentation, augmented_name
from fe_fusion_vpr_ros.training.recordings import Traverse, traverse_samples

#: No perturbation at all: each test switches on the one it checks.
NOTHING = Augmentation(copies=1, gamma=(1.0, 1.0), gain=(1.0, 1.0), blur_sigma_px=0.0, noise_std=0.0,
                       event_keep=(1.0, 1.0), noise_events_per_pixel=0.0, hot_pixels=0, rotation_deg=0.0,
                       shift_fraction=0.0)


def _keyframe(stamp_ns: int = 5_000_000_000) -> Keyframe:
    rng = np.random.default_rng(3)
    gray = rng.uniform(0.05, 0.95, (60, 80)).astype(np.float32)
    counts = rng.poisson(4.0, (2, 60, 80)).astype(np.int32)
    events = EventFrame(stamp_ns=stamp_ns, start_ns=stamp_ns - 40_000_000, counts=counts,
                        event_count=int(counts.sum()), empty=False, complete=True, clipped=False)
    return Keyframe(stamp_ns, gray, events, position=(1.0, 2.0, 0.0))


def test_copies_are_seeded_by_the_seed_and_stamp_and_keep_what_is_not_perturbed() -> None:
    keyframe = _keyframe()
    augmentation = Augmentation(copies=3, seed=4)
    copies = list(augmentation.copies_of(keyframe))
    again = list(augmentation.copies_of(keyframe))
    assert len(copies) == 3
    for copy, same in zip(copies, again, strict=True):
        assert np.array_equal(copy.gray, same.gray) and np.array_equal(copy.event_frame.counts, same.event_frame.counts)
        assert copy.stamp_ns == keyframe.stamp_ns and copy.position == keyframe.position
        assert copy.gray.shape == keyframe.gray.shape and copy.gray.dtype == np.float32
        assert copy.gray.min() >= 0.0 and copy.gray.max() <= 1.0
        assert copy.event_frame.counts.dtype == np.int32 and copy.event_frame.counts.min() >= 0
        assert copy.event_frame.event_count == copy.event_frame.counts.sum()
    assert not np.array_equal(copies[0].gray, copies[1].gray)  # each copy draws anew
    other_seed = next(Augmentation(copies=1, seed=5).copies_of(keyframe))
    assert not np.array_equal(other_seed.gray, copies[0].gray)
    assert list(Augmentation().copies_of(keyframe)) == []  # copies=0 is no augmentation


def test_gamma_and_gain_are_one_power_law_within_their_ranges() -> None:
    keyframe = _keyframe()
    copy = next(dataclasses.replace(NOTHING, gamma=(0.4, 2.5), gain=(0.3, 1.3), seed=1).copies_of(keyframe))
    # out = gain * in ** gamma (clipped at 1): log(out) is linear in log(in); fit it on the pixels
    # below the clip and check every one lies on the line.
    unclipped = copy.gray < 1.0
    assert unclipped.mean() > 0.5
    x = np.log(keyframe.gray[unclipped].astype(np.float64))
    y = np.log(copy.gray[unclipped].astype(np.float64))
    gamma, log_gain = np.polyfit(x, y, 1)
    assert 0.4 <= gamma <= 2.5 and 0.3 <= np.exp(log_gain) <= 1.3
    assert np.abs(y - (gamma * x + log_gain)).max() < 1e-4


def test_event_thinning_keeps_the_drawn_fraction_and_never_adds_events() -> None:
    keyframe = _keyframe()
    counts = keyframe.event_frame.counts
    copy = next(dataclasses.replace(NOTHING, event_keep=(0.5, 0.5)).copies_of(keyframe))
    thinned = copy.event_frame.counts
    assert (thinned <= counts).all()
    total = counts.sum()  # binomial(total, 0.5): mean total / 2, deviation sqrt(total) / 2
    assert abs(thinned.sum() - total / 2) < 5 * np.sqrt(total) / 2


def test_noise_events_and_hot_pixels_only_add() -> None:
    keyframe = _keyframe()
    noisy = next(dataclasses.replace(NOTHING, noise_events_per_pixel=0.5, hot_pixels=30, seed=2).copies_of(keyframe))
    assert (noisy.event_frame.counts >= keyframe.event_frame.counts).all()
    assert noisy.event_frame.counts.sum() > keyframe.event_frame.counts.sum()


def _spot(image: np.ndarray) -> np.ndarray:
    """(x, y) of the brightest point, by its intensity-weighted centroid."""
    weights = np.where(image >= 0.5 * image.max(), image, 0.0).astype(np.float64)
    rows, cols = np.indices(image.shape)
    return np.array([(cols * weights).sum(), (rows * weights).sum()]) / weights.sum()


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_rotation_and_shift_move_frame_and_events_alike_within_their_ranges(seed: int) -> None:
    # One bright spot off the centre, in the frame and (at twice the resolution) in the events:
    # after the warp both spots lie where a rotation about the centre by at most rotation_deg
    # plus a shift of at most shift_fraction of each side puts them, at the same image fraction.
    keyframe = _keyframe()
    frame = np.full((60, 80), 0.1, np.float32)
    frame[14:17, 59:62] = 0.9
    counts = np.zeros((2, 120, 160), np.int32)
    counts[:, 29:33, 119:123] = 7
    events = dataclasses.replace(keyframe.event_frame, counts=counts, event_count=int(counts.sum()))
    keyframe = dataclasses.replace(keyframe, gray=frame, event_frame=events)
    warp = dataclasses.replace(NOTHING, rotation_deg=8.0, shift_fraction=0.05, seed=seed)
    copy = next(warp.copies_of(keyframe))
    moved_frame = _spot(copy.gray) / (80, 60)
    moved_events = _spot(copy.event_frame.counts[0].astype(np.float32)) / (160, 120)
    assert np.abs(moved_frame - moved_events).max() < 0.02  # still registered
    assert copy.event_frame.counts.sum() == copy.event_frame.event_count > 0
    assert set(np.unique(copy.event_frame.counts)) <= {0, 7}  # nearest neighbour: whole counts
    # after = R(angle) (before - centre) + centre + shift for some |angle| <= 8 deg and
    # |shift| <= (4, 3) px: search the angles, and the remaining shift must lie in the box.
    centre, before, after = np.array([39.5, 29.5]), _spot(frame), moved_frame * (80, 60)
    fits = []
    for angle in np.radians(np.linspace(-8.0, 8.0, 161)):
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        shift = after - centre - rotation @ (before - centre)
        fits.append(abs(shift[0]) <= 4.0 + 0.5 and abs(shift[1]) <= 3.0 + 0.5)
    assert any(fits)
    assert not np.allclose(moved_frame, before / (80, 60), atol=1e-3)  # something moved


@pytest.mark.parametrize('field, value', [('gamma', (0.0, 1.0)), ('gain', (2.0, 1.0)), ('event_keep', (0.5, 1.5)),
                                          ('copies', -1), ('noise_std', float('nan')), ('shift_fraction', 0.5),
                                          ('rotation_deg', -1.0)])
def test_bad_ranges_are_refused_naming_the_setting(field: str, value: object) -> None:
    with pytest.raises(TrainingError, match=f'augmentation: {field}'):
        Augmentation(**{field: value})


@pytest.mark.slow
def test_a_sample_cache_holds_each_traverse_with_its_copies_after_it(simulated_drive, tmp_path: Path) -> None:
    bag = simulated_drive(3, 'daytime', 1).bag
    model = load_model_config({**load_model_config(DEFAULT_MODEL).to_dict(), **TINY})
    config = PipelineConfig.distance_keyframes(4.0)
    options = RecordingOptions(position_topic='/ground_truth/pose')
    traverses = [Traverse(bag, name='0-map')]
    plain = traverse_samples(tmp_path / 'plain', traverses, model, config, options, GeoReference())
    augmented = traverse_samples(tmp_path / 'aug', traverses, model, config, options, GeoReference(),
                                 augmentation=Augmentation(copies=2, seed=0))
    names = ('0-map', augmented_name('0-map', 1), augmented_name('0-map', 2))
    assert augmented.traverse_names() == names  # the original first: it stays the set's database
    originals = augmented.indices_of('0-map')
    assert np.array_equal(augmented.frames[originals], plain.frames)  # the originals are untouched
    for name in names[1:]:
        rows = augmented.indices_of(name)
        assert np.array_equal(augmented.stamps_ns[rows], plain.stamps_ns)
        assert np.array_equal(augmented.positions[rows], plain.positions)
        assert not np.array_equal(augmented.frames[rows], plain.frames)
    assert augmented.content_sha256 != plain.content_sha256
    # No copies is the very cache of no augmentation (same key: opened, not rebuilt).
    stamp = (tmp_path / 'plain' / 'meta.json').stat().st_mtime_ns
    again = traverse_samples(tmp_path / 'plain', traverses, model, config, options, GeoReference(),
                             augmentation=Augmentation(copies=0))
    assert again.content_sha256 == plain.content_sha256
    assert (tmp_path / 'plain' / 'meta.json').stat().st_mtime_ns == stamp
