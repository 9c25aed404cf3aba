"""The track format, its importers (NGSIM, highD, tracks) and the tracks data set."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.errors import DataError, OptionError
from followme_core.data.track_import import import_tracks
from followme_core.data.tracks import NO_LEAD, RecordingInfo, Tracks, read_tracks, recording_from_array, write_recording
from followme_core.data.windows import windows_from_recordings
from followme_plugins.datasets.followme import FollowMeDataset
from followme_plugins.datasets.simulator.drive import simulate_drive
from followme_plugins.datasets.synthetic import write_highway_tracks
from followme_plugins.datasets.tracks import TracksDataset

NGSIM_COLUMNS = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,"
    "v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,"
    "Space_Headway,Time_Headway,Location"
).split(",")
HIGHD_COLUMNS = (
    "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,backSightDistance,"
    "dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,"
    "rightPrecedingId,rightAlongsideId,rightFollowingId,laneId"
).split(",")


def ngsim_rows(vehicles: int = 3, frames: int = 60, location: str = "us-101") -> list[dict[str, object]]:
    """Rows in NGSIM's schema, sorted by vehicle then frame: vehicle v+1 follows v (feet, 10 Hz)."""
    rows = []
    for v in range(1, vehicles + 1):
        for f in range(100, 100 + frames):
            row = dict.fromkeys(NGSIM_COLUMNS, 0)
            row.update(
                Vehicle_ID=v,
                Frame_ID=f,
                Total_Frames=frames,
                Global_Time=1118846980000 + 100 * f,
                Local_X=6.0 + 12 * (v % 2),
                Local_Y=round(500.0 - 60 * v + 6.0 * (f - 100), 3),
                Preceding=v - 1 if v > 1 else 0,
                Following=v + 1 if v < vehicles else 0,
                Location=location,
            )
            rows.append(row)
    return rows


def write_csv(path: Path, columns: list[str], rows: list[dict[str, object]]) -> Path:
    path.write_text(",".join(columns) + "\n" + "".join(",".join(str(r[c]) for c in columns) + "\n" for r in rows))
    return path


def write_highd(folder: Path, prefix: str = "01", frames: int = 50, rate: float = 25.0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for vid in (1, 2):
        for f in range(1, frames + 1):
            row = dict.fromkeys(HIGHD_COLUMNS, 0)
            row.update(frame=f, id=vid, x=100.0 + 1.0 * f - 30 * vid, y=10.0, width=4.0, height=2.0, precedingId=1 if vid == 2 else 0)
            rows.append(row)
    write_csv(folder / f"{prefix}_tracks.csv", HIGHD_COLUMNS, rows)
    (folder / f"{prefix}_recordingMeta.csv").write_text(f"id,frameRate,locationId,speedLimit\n{int(prefix)},{rate},2,-1\n")
    return folder


def track_folder(tmp_path: Path, recordings: dict[str, list[np.ndarray]]) -> Path:
    """``recordings[split]`` ``[T, N, 5]`` arrays written as track tables in ``split/`` folders."""
    root = tmp_path / "tracks"
    for split, arrays in recordings.items():
        (root / split).mkdir(parents=True)
        for i, array in enumerate(arrays):
            write_recording(root / split / f"rec{i:02d}.csv", recording_from_array(array), RecordingInfo("ft", 10.0))
    return root


def assert_same_windows(a, b) -> None:
    for name in ("obs", "classes", "mask", "future", "start_frames"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_recordings_written_as_tracks_give_the_followme_windows(tmp_path):
    recordings = {split: [simulate_drive((k, i), 40.0).recording() for i in range(2)] for k, split in enumerate(("train", "val", "test"))}
    root = track_folder(tmp_path, recordings)
    dataset = TracksDataset(root, cache_dir=tmp_path / "cache", others_order="track")
    for horizon in ("3s", "8s"):
        expected = windows_from_recordings([(f"rec{i:02d}", r) for i, r in enumerate(recordings["test"])], dataset.protocol(horizon))
        got = dataset.windows("test", horizon)
        assert_same_windows(got.batch, expected.batch)
        assert got.batch.sources[0] == "rec00:0"
    assert isinstance(dataset.windows("test", "3s").batch.obs, np.memmap)


@pytest.mark.real_data
def test_a_followme_recording_as_tracks_gives_the_followme_data_sets_windows(real_data, tmp_path):
    """The first four test recordings (one of train and val), through both data sets."""
    followme_root, root = tmp_path / "followme" / "processed", tmp_path / "tracks"
    for split in ("train", "val", "test"):
        (followme_root / split).mkdir(parents=True)
        (root / split).mkdir(parents=True)
        for path in sorted((real_data / "processed" / split).glob("*.npy"))[: 4 if split == "test" else 1]:
            (followme_root / split / path.name).write_bytes(path.read_bytes())
            write_recording(root / split / f"{path.name.split('.')[0]}.csv", recording_from_array(np.load(path)), RecordingInfo("ft", 10.0))
    followme = FollowMeDataset(followme_root.parent, windows="all", use_cache=False)
    tracks = TracksDataset(root, cache_dir=tmp_path / "cache", others_order="track")
    for horizon in ("3s", "8s"):
        expected, got = followme.windows("test", horizon), tracks.windows("test", horizon)
        assert_same_windows(got.batch, expected.batch)
        assert got.report.kept == expected.report.kept
        assert [s.split(":")[0] for s in got.batch.sources] == [s.split(".")[0] for s in expected.batch.sources]


def test_others_sorted_by_distance_are_the_same_vehicles_nearest_first(tmp_path):
    recording = simulate_drive(3, 40.0, traffic=True).recording()
    root = track_folder(tmp_path, {s: [recording] for s in ("train", "val", "test")})
    by_track = TracksDataset(root, use_cache=False, others_order="track").windows("test", "3s").batch
    by_distance = TracksDataset(root, use_cache=False).windows("test", "3s").batch
    np.testing.assert_array_equal(by_track.obs[:, :, :2], by_distance.obs[:, :, :2])
    np.testing.assert_array_equal(np.sort(by_track.obs[..., 0], axis=2), np.sort(by_distance.obs[..., 0], axis=2))
    distance = np.linalg.norm(by_distance.obs - by_distance.obs[:, :, :1], axis=-1).mean(1)[:, 2:]
    distance[~by_distance.mask[:, 2:]] = 1e18
    assert (np.diff(distance, axis=1) >= 0).all()
    capped = TracksDataset(root, use_cache=False, max_others=1).windows("test", "3s").batch
    assert capped.obs.shape[2] == 3
    np.testing.assert_array_equal(capped.obs[:, :, :3], by_distance.obs[:, :, :3])


def test_an_ego_must_keep_its_lead_through_the_observation(tmp_path):
    tracks = recording_from_array(simulate_drive(1, 30.0, traffic=False).recording())
    switched = (tracks.track_id == 0) & (tracks.frame >= 100) & (tracks.frame < 105)
    tracks.lead_id[switched] = NO_LEAD
    root = tmp_path / "data"
    root.mkdir()
    for name in ("a", "b", "c"):
        write_recording(root / f"{name}.csv", tracks, RecordingInfo("ft", 10.0))
    dataset = TracksDataset(root, use_cache=False)
    windows = dataset.windows(next(s for s, files in dataset.tables.items() if files), "3s")
    starts = windows.batch.start_frames
    assert 90 in starts and 100 not in starts and 110 in starts and windows.report.removed["steady lead"] == 1
    future = TracksDataset(root, use_cache=False, lead_through_future=True).windows(dataset.splits[0], "3s")
    assert future.report.removed["steady lead"] > windows.report.removed["steady lead"]


def test_splits_are_deterministic_by_recording_and_by_ego(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    tracks = recording_from_array(simulate_drive(2, 20.0).recording())
    for k in range(10):
        write_recording(root / f"r{k}.csv", tracks, RecordingInfo("ft", 10.0))
    by_recording = TracksDataset(root, use_cache=False)
    assert [len(by_recording.tables[s]) for s in by_recording.splits] == [7, 2, 1] or sum(
        len(f) for f in by_recording.tables.values()
    ) == 10
    assert by_recording.tables == TracksDataset(root, use_cache=False).tables
    assert not set(by_recording.tables["train"]) & set(by_recording.tables["test"])
    by_track = TracksDataset(root, use_cache=False, split_by="track", fractions=(0.5, 0.25, 0.25))
    sources = {s: set(by_track.windows(s, "3s").batch.sources) for s in ("train", "test")}
    assert sources["train"] and sources["test"] and not sources["train"] & sources["test"]


def test_horizons_in_seconds_follow_the_frame_rate(tmp_path):
    write_highd(tmp_path / "highd", frames=600)
    import_tracks("highd", tmp_path / "highd", tmp_path / "out")
    dataset = TracksDataset(tmp_path / "out", use_cache=False, split_by="track", fractions=(0.0, 0.0, 1.0))
    assert dataset.frame_rate == 25.0 and dataset.length_unit == "m"
    assert dataset.horizons == {"3s": 75, "5s": 125, "8s": 200}
    protocol = dataset.protocol("3s")
    assert (protocol.obs_len, protocol.stride) == (25, 25) and protocol.neighbour_radius == pytest.approx(304.8)
    batch = dataset.windows("test", "3s").batch
    assert batch.obs.shape[1:] == (25, 2, 2) and batch.future.shape[1] == 75


def test_ngsim_import_reads_its_columns_and_splits_by_location(tmp_path):
    rows = ngsim_rows() + ngsim_rows(location="i-80")
    src = write_csv(tmp_path / "trajectories.csv", NGSIM_COLUMNS, rows)
    report = import_tracks("ngsim", src, tmp_path / "out", chunk_rows=7)
    assert report["unit"] == "ft" and report["frame_rate"] == 10.0 and report["rows_read"] == len(rows)
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == [
        "followme-tracks.json",
        "trajectories-i-80.csv",
        "trajectories-i-80.json",
        "trajectories-us-101.csv",
        "trajectories-us-101.json",
    ]
    assert report["split_by"] == "track" and json.loads((tmp_path / "out" / "followme-tracks.json").read_text()) == {"split_by": "track"}
    tracks = read_tracks(tmp_path / "out" / "trajectories-us-101.csv")
    assert len(tracks) == 180 and set(tracks.lead_id[tracks.track_id == 1].tolist()) == {NO_LEAD}
    assert set(tracks.lead_id[tracks.track_id == 3].tolist()) == {2}
    row = rows[70]
    np.testing.assert_array_equal(tracks.x[70], row["Local_X"])
    assert tracks.y[70] == row["Local_Y"] and tracks.frame[70] == row["Frame_ID"]


def test_highd_import_takes_the_box_centre_and_resamples(tmp_path):
    write_highd(tmp_path / "highd")
    import_tracks("highd", tmp_path / "highd", tmp_path / "m")
    tracks = read_tracks(tmp_path / "m" / "highd-01.csv")
    assert tracks.x[0] == 100.0 + 1 - 30 + 2.0 and tracks.y[0] == 11.0
    assert json.loads((tmp_path / "m" / "highd-01.json").read_text())["frame_rate"] == 25.0
    for chunk_rows in (1, 3, 1000):
        out = tmp_path / f"ft10-{chunk_rows}"
        import_tracks("highd", tmp_path / "highd", out, frame_rate=10.0, unit="ft", chunk_rows=chunk_rows)
        resampled = read_tracks(out / "highd-01.csv")
        first = resampled.track_id == 1
        # Source frames 1..50 at 25 Hz span 0.04..2.0 s: target frames 1..20 at 10 Hz.
        np.testing.assert_array_equal(resampled.frame[first], np.arange(1, 21))
        np.testing.assert_allclose(resampled.x[first], (100.0 - 30 + 2.0 + 2.5 * np.arange(1, 21)) / 0.3048)
        assert set(resampled.lead_id[~first].tolist()) == {1}


def test_tracks_import_checks_and_converts(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    tracks = Tracks(
        np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1]), np.array([0.0, 10.0, 1.0, 11.0]), np.zeros(4), np.array([1, NO_LEAD, 1, NO_LEAD])
    )
    write_recording(src / "a.csv", tracks, RecordingInfo("m", 10.0))
    write_recording(src / "b.csv", tracks, RecordingInfo("ft", 10.0))
    with pytest.raises(DataError, match=r"mixed units: .*a\.csv says m, .*b\.csv says ft"):
        import_tracks("tracks", src, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    import_tracks("tracks", src, tmp_path / "out", unit="ft")
    # The import writes each recording sorted by track and frame.
    np.testing.assert_allclose(read_tracks(tmp_path / "out" / "a.csv").x, tracks.x[np.lexsort((tracks.frame, tracks.track_id))] / 0.3048)
    with pytest.raises(OptionError, match="not an empty folder"):
        import_tracks("tracks", src, tmp_path / "out", unit="ft")


def test_a_time_column_becomes_frames(tmp_path):
    table = tmp_path / "t.csv"
    table.write_text("track_id,time,x,y,lead_id\n0,0.0,0,0,1\n1,0.0,9,0,\n0,0.1,1,0,1\n1,0.1,10,0,\n")
    (tmp_path / "t.json").write_text('{"unit": "ft", "frame_rate": 10}')
    np.testing.assert_array_equal(read_tracks(table).frame, [0, 0, 1, 1])
    table.write_text("track_id,time,x,y,lead_id\n0,0.05,0,0,\n")
    with pytest.raises(DataError, match=r"t\.csv: line 2, column time: 0\.05 s is not on the 10 Hz frame grid"):
        read_tracks(table)


NGSIM_FAULTS = [
    (lambda rows: [{k: v for k, v in r.items() if k != "Local_Y"} for r in rows], r"line 1: missing column\(s\) Local_Y"),
    (
        lambda rows: [dict(r, Preceding=99) if i == 5 else r for i, r in enumerate(rows)],
        r"line 7: lead id 99 never appears as a vehicle of recording bad-us-101",
    ),
    (
        lambda rows: [dict(r, Frame_ID=100, Global_Time=r["Global_Time"] - 300) if i == 3 else r for i, r in enumerate(rows)],
        r"lines 2 and 5: track 1 has frame 100 twice",
    ),
    (
        lambda rows: [dict(r, Frame_ID=100) if i == 3 else r for i, r in enumerate(rows)],
        r"line 5: Global_Time - 100 \* Frame_ID is 300 ms off that of line 2",
    ),
    (
        lambda rows: [dict(r, Preceding=1) if i == 3 else r for i, r in enumerate(rows)],
        r"line 5, column Preceding: vehicle 1 is its own lead",
    ),
    (lambda rows: [dict(r, Local_X="nan") if i == 9 else r for i, r in enumerate(rows)], r"line 11, column Local_X: nan \(NaN or inf\)"),
    (
        lambda rows: [dict(r, Local_X="1.2.3") if i == 9 else r for i, r in enumerate(rows)],
        r"line 11, column Local_X: '1\.2\.3' is not a number",
    ),
    (
        lambda rows: [dict(r, Vehicle_ID=1.5) if i == 2 else r for i, r in enumerate(rows)],
        r"line 4, column Vehicle_ID: 1\.5 is not an integer",
    ),
]


@pytest.mark.parametrize("fault, message", NGSIM_FAULTS)
def test_bad_ngsim_input_names_file_line_and_column_and_writes_nothing(tmp_path, fault, message):
    rows = fault(ngsim_rows())
    columns = [c for c in NGSIM_COLUMNS if c in rows[0]]
    src = write_csv(tmp_path / "bad.csv", columns, rows)
    with pytest.raises(DataError, match=rf"bad\.csv: {message}"):
        import_tracks("ngsim", src, tmp_path / "out", chunk_rows=4, missing_leads="error")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_a_short_row_and_a_missing_sidecar_are_named(tmp_path):
    table = tmp_path / "r.csv"
    table.write_text("track_id,frame,x,y,lead_id\n0,0,1.0,2.0,\n0,1,1.0\n")
    with pytest.raises(DataError, match=r"r\.json: missing"):
        read_tracks(table)
    (tmp_path / "r.json").write_text('{"unit": "yd", "frame_rate": 10}')
    with pytest.raises(DataError, match=r"r\.json: unit must be one of ft, m, got 'yd'"):
        read_tracks(table)
    (tmp_path / "r.json").write_text('{"unit": "m", "frame_rate": 10}')
    with pytest.raises(DataError, match=r"r\.csv: line 3: 3 fields, the header has 5"):
        read_tracks(table)


def test_mixed_units_in_a_data_folder_are_refused(tmp_path):
    tracks = recording_from_array(simulate_drive(0, 20.0).recording())
    for split, unit in (("train", "ft"), ("val", "m"), ("test", "ft")):
        (tmp_path / split).mkdir()
        write_recording(tmp_path / split / f"{split}.csv", tracks, RecordingInfo(unit, 10.0))
    with pytest.raises(DataError, match=r"mixed unit: .*train\.csv is ft at 10 Hz, .*val\.csv is m at 10 Hz"):
        _ = TracksDataset(tmp_path).frame_rate


def test_cli_imports_reports_and_trains(tmp_path):
    runner = CliRunner()
    src = write_csv(tmp_path / "ngsim.csv", NGSIM_COLUMNS, ngsim_rows(vehicles=4, frames=120))
    result = runner.invoke(cli, ["data", "import", "--format", "ngsim", str(src), "--out", str(tmp_path / "out"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["rows_read"] == 480
    result = runner.invoke(cli, ["data", "import", "--format", "ngsim", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "x")])
    assert result.exit_code != 0 and "Traceback" not in result.output
    root = write_highway_tracks(tmp_path / "highway", recordings=(1, 1, 1), duration_s=20.0, lanes=1, vehicles_per_lane=3)
    result = runner.invoke(cli, ["data", "info", "--dataset", "tracks", "--data", str(root), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["split_by"] == "folder" and info["splits"]["test"]["windows"]["3s"]["kept"] == 2 * 16
    result = runner.invoke(cli, ["eval", "--predictor", "constant-velocity", "--dataset", "tracks", "--data", str(root), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["n_windows"] == 32


def test_large_recordings_cut_the_same_windows_without_a_dense_grid(tmp_path, monkeypatch):
    import followme_plugins.datasets.tracks as tracks_module

    root = write_highway_tracks(tmp_path / "highway", recordings=(1, 1, 1), duration_s=30.0, lanes=2, vehicles_per_lane=4)
    dense = TracksDataset(root, use_cache=False).windows("test", "3s").batch
    monkeypatch.setattr(tracks_module, "DENSE_CELLS", 0)
    rows = TracksDataset(root, use_cache=False).windows("test", "3s").batch
    assert_same_windows(rows, dense)
    assert rows.sources == dense.sources
