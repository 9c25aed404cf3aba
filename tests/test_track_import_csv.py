"""Real exports in: CSV read as CSV, NGSIM periods apart, unsorted rows sorted, excerpts' missing leads dropped."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli
from followme_core.data.track_import import import_tracks
from followme_core.data.tracks import NO_LEAD, read_csv_chunks, read_tracks, Column
from followme_core.errors import DataError

from .test_tracks import NGSIM_COLUMNS, ngsim_rows

#: 2005-06-15 07:50 and 08:05 Pacific daylight time as the epoch ms of each period's frame 0.
PERIOD_STARTS = (1118847000000, 1118847900000)


def period_rows(start_ms: int, vehicles: int, frames: int, location: str = "us-101") -> list[dict[str, object]]:
    """NGSIM rows of one period: vehicle v+1 follows v, frames from 1, positions past 1,000 ft so they need thousands separators."""
    rows = ngsim_rows(vehicles=vehicles, frames=frames, location=location)
    for row in rows:
        row["Frame_ID"] = int(row["Frame_ID"]) - 99
        row["Global_Time"] = start_ms + 100 * int(row["Frame_ID"])
        row["Local_Y"] = round(float(row["Local_Y"]) + 1000.0 + start_ms % 7, 3)
        row["Global_X"] = 6042000.123 + float(row["Local_Y"])
    return rows


def spreadsheet_csv(path: Path, rows: list[dict[str, object]], header: list[str], seed: int = 0) -> Path:
    """``rows`` shuffled, written as a spreadsheet program in an English locale saves them: a BOM, CRLF line ends and
    numbers of 1,000 and more with thousands separators, quoted."""
    order = np.random.default_rng(seed).permutation(len(rows))
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(header)
    for i in order.tolist():
        writer.writerow([_grouped(rows[i][c]) for c in NGSIM_COLUMNS])
    path.write_text("\ufeff" + buffer.getvalue(), newline="")
    return path


def _grouped(value: object) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) >= 1000:
        return f"{value:,}" if isinstance(value, int) else f"{value:,.3f}"
    return str(value)


def test_the_export_as_a_spreadsheet_saves_it_imports_with_every_position_and_evaluates(tmp_path):
    # Two periods of one location that reuse vehicle ids 1..20, as the combined export has them; vehicle 1's lead
    # (id 99) is outside this excerpt. Lower-case header, as NGSIM's web API writes it.
    first, second = period_rows(PERIOD_STARTS[0], 20, 150), period_rows(PERIOD_STARTS[1], 20, 150)
    for row in first[:150]:
        row["Preceding"] = 99
    src = spreadsheet_csv(tmp_path / "trajectories.csv", first + second, [c.lower() for c in NGSIM_COLUMNS])
    assert '"1,' in src.read_text() and src.read_bytes().startswith(b"\xef\xbb\xbf") and b"\r\n" in src.read_bytes()
    report = import_tracks("ngsim", src, tmp_path / "out")
    names = [r["name"] for r in report["recordings"]]
    assert sorted(names) == ["trajectories-us-101-20050615T145000Z", "trajectories-us-101-20050615T150500Z"]
    assert report["rows_read"] == 6000 and report["leads_dropped"] == 150 and report["thousands_separators"] > 0
    for rows, name in ((first, names[0]), (second, names[1])):
        tracks = read_tracks(tmp_path / "out" / f"{name}.csv")
        expected = sorted((r["Vehicle_ID"], r["Frame_ID"], r["Local_X"], r["Local_Y"]) for r in rows)
        got = list(zip(tracks.track_id.tolist(), tracks.frame.tolist(), tracks.x.tolist(), tracks.y.tolist()))
        assert got == expected
    dropped = read_tracks(tmp_path / "out" / f"{names[0]}.csv")
    assert set(dropped.lead_id[dropped.track_id == 1].tolist()) == {NO_LEAD}
    assert set(dropped.lead_id[dropped.track_id == 2].tolist()) == {1}
    result = CliRunner().invoke(
        cli, ["eval", "--predictor", "constant-velocity", "--dataset", "tracks", "--data", str(tmp_path / "out"), "--json"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["n_windows"] > 0


def test_quoted_fields_never_shift_the_columns(tmp_path):
    # A quoted Global_Time with thousands separators before Local_X: a reader that splits at every comma reads Local_X
    # from Global_Time's digits.
    rows = ngsim_rows(vehicles=2, frames=20)
    path = tmp_path / "quoted.csv"
    lines = [",".join(NGSIM_COLUMNS)]
    for r in rows:
        lines.append(",".join(f'"{r[c]:,}"' if c == "Global_Time" else str(r[c]) for c in NGSIM_COLUMNS))
    path.write_text("\n".join(lines) + "\n")
    values = [v for _, v in read_csv_chunks(path, [Column("Local_X"), Column("Global_Time", "int")], chunk_rows=7)]
    np.testing.assert_array_equal(np.concatenate([v["Local_X"] for v in values]), [r["Local_X"] for r in rows])
    np.testing.assert_array_equal(np.concatenate([v["Global_Time"] for v in values]), [r["Global_Time"] for r in rows])


@pytest.mark.parametrize(
    "line, message",
    [
        ("1,2,1,309.5,4,", r"line 3: 6 fields, the header has 5 \(a comma inside a number\?"),
        ('1,2,"1,5",4,', r"line 3, column x: '1,5' is not a number \(a decimal comma\? write a point\)"),
        ('1,2,"3,4', r"line 3: a quoted field does not end on its line"),
    ],
)
def test_commas_that_are_not_thousands_separators_are_refused(tmp_path, line, message):
    table = tmp_path / "t.csv"
    table.write_text(f"track_id,frame,x,y,lead_id\n0,1,2.0,3.0,\n{line}\n")
    (tmp_path / "t.json").write_text('{"unit": "ft", "frame_rate": 10}')
    with pytest.raises(DataError, match=message):
        import_tracks("tracks", table, tmp_path / "out")


def test_track_tables_from_a_spreadsheet_import_sorted(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    table = src / "mine.csv"
    table.write_bytes(
        b'\xef\xbb\xbfTrack_ID,Frame,X,Y,Lead_ID\r\n1,1,"1,000.5",0,\r\n0,1,990,0,1\r\n0,0,"1,001",0,1\r\n\r\n1,0,"1,010.25",0,\r\n'
    )
    (src / "mine.json").write_text('{"unit": "ft", "frame_rate": 10}')
    report = import_tracks("tracks", src, tmp_path / "out")
    tracks = read_tracks(tmp_path / "out" / "mine.csv")
    assert report["thousands_separators"] == 3 and report["rows_read"] == 4
    assert list(zip(tracks.track_id.tolist(), tracks.frame.tolist(), tracks.x.tolist())) == [
        (0, 0, 1001.0),
        (0, 1, 990.0),
        (1, 0, 1010.25),
        (1, 1, 1000.5),
    ]


def test_a_file_without_line_breaks_and_a_header_only_file_are_refused(tmp_path, monkeypatch):
    import followme_core.data.tracks as tracks_module

    monkeypatch.setattr(tracks_module, "MAX_LINE_CHARS", 1000)
    monkeypatch.setattr(tracks_module, "BLOCK_CHARS", 300)
    table = tmp_path / "t.csv"
    (tmp_path / "t.json").write_text('{"unit": "ft", "frame_rate": 10}')
    table.write_text("track_id,frame,x,y,lead_id\n" + "0,1,2.0,3.0," * 200)
    with pytest.raises(DataError, match=r"t\.csv: line 2 is longer than 1,000 characters"):
        import_tracks("tracks", table, tmp_path / "out")
    table.write_text("track_id,frame,x,y,lead_id\n")
    with pytest.raises(DataError, match=r"t\.csv: no rows after the header"):
        import_tracks("tracks", table, tmp_path / "out")


def test_data_info_names_an_empty_split_and_carries_on(tmp_path):
    src = spreadsheet_csv(tmp_path / "few.csv", period_rows(PERIOD_STARTS[0], 3, 150), NGSIM_COLUMNS)
    import_tracks("ngsim", src, tmp_path / "out")
    runner = CliRunner()
    result = runner.invoke(cli, ["data", "info", "--dataset", "tracks", "--data", str(tmp_path / "out"), "--json"])
    assert result.exit_code == 0, result.output
    splits = json.loads(result.stdout)["splits"]
    empty = [(split, h) for split, facts in splits.items() for h, counts in facts["windows"].items() if counts["kept"] == 0]
    assert empty, "expected a split without windows from two egos"
    split, horizon = empty[0]
    assert f"{split} split at {horizon}: no windows" in splits[split]["windows"][horizon]["error"]
    result = runner.invoke(
        cli,
        [
            "eval",
            "--predictor",
            "constant-velocity",
            "--dataset",
            "tracks",
            "--data",
            str(tmp_path / "out"),
            "--split",
            split,
            "--horizon",
            horizon,
        ],
    )
    assert result.exit_code == 1 and f"{split} split at {horizon}: no windows" in result.stderr


def test_ngsims_per_period_txt_files_import_like_the_csv(tmp_path):
    from followme_core.data.track_import import NGSIM_TXT_COLUMNS

    rows = period_rows(PERIOD_STARTS[0], 3, 40)
    for row in rows:
        row["v_Length"], row["v_Width"] = 14.5, 6.0
    (tmp_path / "txt").mkdir()
    txt = tmp_path / "txt" / "trajectories-0750am-0805am.txt"
    txt.write_text("".join("  ".join(f"{row[c]:>8}" for c in NGSIM_TXT_COLUMNS) + "\r\n" for row in rows[::-1]))
    report = import_tracks("ngsim", tmp_path / "txt", tmp_path / "out")
    assert [r["name"] for r in report["recordings"]] == ["trajectories-0750am-0805am"] and report["rows_read"] == 120
    tracks = read_tracks(tmp_path / "out" / "trajectories-0750am-0805am.csv")
    assert list(zip(tracks.track_id.tolist(), tracks.frame.tolist(), tracks.y.tolist())) == sorted(
        (r["Vehicle_ID"], r["Frame_ID"], r["Local_Y"]) for r in rows
    )
    txt.write_text("1 2 3\n")
    with pytest.raises(DataError, match=r"line 1: 3 fields; NGSIM's \.txt trajectory files have 18 separated by spaces"):
        import_tracks("ngsim", txt, tmp_path / "out2")


def test_the_web_apis_csv_with_every_field_quoted_imports(tmp_path):
    # data.transportation.gov's API writes lower-case names and quotes every field.
    rows = period_rows(PERIOD_STARTS[0], 3, 30)
    buffer = io.StringIO()
    writer = csv.writer(buffer, quoting=csv.QUOTE_ALL)
    writer.writerow([c.lower() for c in NGSIM_COLUMNS])
    writer.writerows([row[c] for c in NGSIM_COLUMNS] for row in rows)
    (tmp_path / "api.csv").write_text(buffer.getvalue())
    report = import_tracks("ngsim", tmp_path / "api.csv", tmp_path / "out")
    tracks = read_tracks(tmp_path / "out" / "api-us-101.csv")
    assert report["rows_read"] == 90 and report["thousands_separators"] == 0
    assert tracks.y.tolist() == [r["Local_Y"] for r in sorted(rows, key=lambda r: (r["Vehicle_ID"], r["Frame_ID"]))]
