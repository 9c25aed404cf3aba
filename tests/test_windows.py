import numpy as np
import pytest

from followme_core.errors import DataError
from followme_core.data.windows import WindowProtocol, build_windows, windows_from_recordings
from followme_plugins.datasets.followme import FollowMeDataset
from tests.helpers import straight_recording

PROTOCOL_COUNTS = {  # PROTOCOL.md: (train, val, test) with the intersection filter, and without
    ("intersections", "3s"): (5441, 1624, 3367),
    ("intersections", "5s"): (5417, 1618, 3351),
    ("intersections", "8s"): (5381, 1609, 3327),
    ("all", "3s"): (7866, 2605, 4686),
    ("all", "5s"): (7814, 2587, 4656),
    ("all", "8s"): (7736, 2560, 4611),
}


def test_windows_follow_the_protocol_on_a_synthetic_recording():
    recording = straight_recording(frames=100, others=2)
    recording[:, 3, :2] = [5000.0, 0.0]  # beyond the 1000 ft neighbour radius
    windows = windows_from_recordings([("rec", recording)], WindowProtocol(pred_len=30))
    batch = windows.batch
    assert batch.start_frames.tolist() == [0, 10, 20, 30, 40, 50]  # t < 100 - 30 - 10
    assert batch.mask.tolist() == [[True, True, True]] * 6
    np.testing.assert_array_equal(batch.obs[1], recording[10:20, :3, :2])
    np.testing.assert_array_equal(batch.future[1], recording[20:50, 0, :2])
    assert windows.report.to_dict()["kept"] == 6


def test_filter_removals_are_reported():
    keep_even = lambda name, rec, starts: starts % 20 == 0  # noqa: E731
    windows = windows_from_recordings([("rec", straight_recording(100))], WindowProtocol(pred_len=30, filter="even"), keep_even)
    assert windows.report.to_dict() == {"candidates": 6, "removed": {"even": 3}, "kept": 3, "skipped_files": {}}


def bad(mutate):
    recording = straight_recording(100)
    mutate(recording)
    return recording


@pytest.mark.parametrize(
    "recording, message",
    [
        (np.zeros((100, 3, 4)), r"expected shape \(T, N, 5\)"),
        (bad(lambda r: r.__setitem__((42, 1, 0), np.nan)), r"NaN or inf at frame 42, row 1"),
        (bad(lambda r: r.__setitem__((7, 2, 3), 1.0)), r"broken one-hot class at frame 7, row 2"),
        (bad(lambda r: r[50, 0, 2:].__setitem__(slice(None), [0, 0, 1])), r"row 0 must be the ego .* frame 50"),
        (bad(lambda r: r[60, 1, 2:].__setitem__(slice(None), [0, 0, 1])), r"row 1 must be the lead .* frame 60"),
        (straight_recording(30), r"shorter than one window"),
    ],
)
def test_bad_recordings_are_named(recording, message):
    with pytest.raises(DataError, match=message):
        windows_from_recordings([("rec", recording)], WindowProtocol(pred_len=30))


def test_truncated_file_is_named(tmp_path):
    path = tmp_path / "PID01_NSF_CPS_NO30_LR_1.daq.csv.npy"
    np.save(path, straight_recording(100))
    path.write_bytes(path.read_bytes()[:-500])
    with pytest.raises(DataError, match=r"PID01.*truncated"):
        build_windows([path], WindowProtocol(pred_len=30))


def test_bad_files_can_be_skipped(tmp_path, capsys):
    good, broken = tmp_path / "good.npy", tmp_path / "broken.npy"
    np.save(good, straight_recording(100))
    broken.write_bytes(b"not an array")
    windows = build_windows([good, broken], WindowProtocol(pred_len=30), skip_bad_files=True)
    assert len(windows.batch) == 6
    assert list(windows.report.skipped_files) == ["broken.npy"]
    assert "skipping broken.npy" in capsys.readouterr().err


def copy_split(src, dst, split, names):
    (dst / "processed" / split).mkdir(parents=True, exist_ok=True)
    for name in names:
        (dst / "processed" / split / name).write_bytes((src / "processed" / split / name).read_bytes())


@pytest.mark.real_data
@pytest.mark.parametrize("mode, horizon", list(PROTOCOL_COUNTS))
def test_real_window_counts_equal_the_protocol(real_data, mode, horizon):
    dataset = FollowMeDataset(real_data, windows=mode)
    counts = tuple(len(dataset.windows(split, horizon).batch) for split in ("train", "val", "test"))
    assert counts == PROTOCOL_COUNTS[mode, horizon]
    batch = dataset.windows("test", horizon).batch
    kept = batch.mask.sum(1)
    assert kept.min() == 2 and kept.max() == 11


@pytest.mark.real_data
def test_cache_is_rebuilt_when_a_recording_changes(real_data, tmp_path):
    names = sorted(p.name for p in (real_data / "processed" / "test").glob("*.npy"))[:2]
    for split in ("train", "val", "test"):
        copy_split(real_data, tmp_path / "data", split, names if split == "test" else [])
    dataset = FollowMeDataset(tmp_path / "data", cache_dir=tmp_path / "cache")
    first = dataset.windows("test", "3s")
    assert len(list((tmp_path / "cache" / "windows").iterdir())) == 1
    assert len(dataset.windows("test", "3s").batch) == len(first.batch)
    changed = tmp_path / "data" / "processed" / "test" / names[0]
    recording = np.load(changed)
    np.save(changed, recording[: len(recording) // 2])
    assert dataset.windows("test", "3s").report.candidates < first.report.candidates
    assert len(list((tmp_path / "cache" / "windows").iterdir())) == 2


def test_missing_data_says_where_to_get_it(tmp_path):
    with pytest.raises(DataError, match=r"followme data download.*github.com/abduallahmohamed/FollowMe.*--dataset synthetic"):
        FollowMeDataset(tmp_path / "nowhere").windows("test", "3s")


def test_data_folder_from_environment(real_data, monkeypatch):
    monkeypatch.setenv("FOLLOWME_DATA", str(real_data))
    assert FollowMeDataset().root == real_data / "processed"
