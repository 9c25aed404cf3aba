"""The example's own tests: followme's conformance suite against its predictor and metric, hand cases,
its data set on a few CSV files, and the whole plugin registered in-process and used through the CLI."""

import json

import numpy as np
import pytest

pytest.importorskip("followme_example", reason="the example plugin is not installed: pip install ./examples/followme-plugin-example")

from click.testing import CliRunner  # noqa: E402

from followme_cli.main import cli  # noqa: E402
from followme_core import DataError, MetricContext, OptionError, VehicleClass  # noqa: E402
from followme_core.testing import check_metric, check_predictor, example_batch, plugins_for_test  # noqa: E402
from followme_example import plugin  # noqa: E402
from followme_example.csv_tracks import CsvTracksDataset, read_tracks  # noqa: E402
from followme_example.ctrv import CTRVPredictor  # noqa: E402
from followme_example.gap_error import GapError, gap_error  # noqa: E402


def write_tracks(path, frames=120, lead_gap=80.0, speed=4.0, other_from=None):
    """A CSV recording: ego and lead along +x at ``speed`` ft/frame, and a parked car seen from frame ``other_from``."""
    lines = ["frame,vehicle,class,x,y"]
    for f in range(frames):
        lines.append(f"{f},7,{VehicleClass.EGO},{speed * f:.3f},0.5")
        lines.append(f"{f},3,{VehicleClass.LEAD},{speed * f + lead_gap:.3f},0.0")
        if other_from is not None and f >= other_from:
            lines.append(f"{f},9,{VehicleClass.OTHER},300.0,-20.0")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def tracks(tmp_path):
    for split in ("train", "val", "test"):
        write_tracks(tmp_path / split / "a.csv")
        write_tracks(tmp_path / split / "b.csv", frames=60, other_from=25)
    return tmp_path


def test_ctrv_conforms():
    check_predictor(CTRVPredictor())


def test_ctrv_follows_a_circle_exactly():
    batch = example_batch()
    radius, rate = 200.0, 0.02  # ft, rad per frame
    angle = rate * np.arange(10 + batch.pred_len)
    circle = radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    obs = batch.obs.copy()
    obs[:, :, 0] = circle[:10]
    circular = type(batch)(obs, batch.classes, batch.mask, batch.pred_len, np.repeat(circle[None, 10:], len(batch), 0))
    nominal = CTRVPredictor().predict(circular, num_samples=1)[:, 0]
    np.testing.assert_allclose(nominal, circular.future, atol=0.05 * radius * rate)


def test_gap_error_conforms_and_is_right_by_hand():
    check_metric(GapError)
    lead = np.array([[[100.0, 0.0], [110.0, 0.0]]])
    truth = np.array([[[20.0, 0.0], [30.0, 0.0]]])  # 80 ft behind the lead
    samples = np.array([[[[25.0, 0.0], [36.0, 0.0]], [[900.0, 0.0], [900.0, 0.0]]]])  # best: 75 ft, then 74 ft behind
    np.testing.assert_allclose(gap_error(samples, truth, lead), [[5.0, 6.0]])
    metric = GapError()
    metric(samples, truth, MetricContext(lead_future=lead))
    assert metric.compute() == pytest.approx(5.5)


def test_csv_tracks_cuts_windows_with_the_lead_future(tracks):
    windows = CsvTracksDataset(str(tracks)).windows("test", "1s")
    batch = windows.batch
    # a.csv: starts 0, 10, ..., 100 (11); b.csv: starts 0..40 (5). The parked car is seen in b's windows from frame 30.
    assert len(batch) == 16 and batch.pred_len == 10 and windows.report.to_dict()["kept"] == 16
    assert (batch.classes[:, :2] == [VehicleClass.EGO, VehicleClass.LEAD]).all()
    assert batch.mask[:, 2].sum() == 2  # b.csv's windows starting at 30 and 40
    np.testing.assert_allclose(batch.lead_future - batch.future, np.broadcast_to([80.0, -0.5], batch.future.shape))
    assert windows.protocol["obs_len"] == 10


def test_csv_tracks_errors_are_one_line(tracks):
    (tracks / "test" / "broken.csv").write_text("frame,vehicle,class,x,y\n0,1,0,nan,0\n")
    with pytest.raises(DataError, match="broken.csv: expected 5 finite columns"):
        CsvTracksDataset(str(tracks)).windows("test", "1s")
    skipped = CsvTracksDataset(str(tracks), skip_bad_files=True).windows("test", "1s")
    assert list(skipped.report.skipped_files) == ["broken.csv"]
    with pytest.raises(OptionError, match="horizon: '9s' is not one of 1s, 2s"):
        CsvTracksDataset(str(tracks)).windows("test", "9s")
    assert read_tracks(tracks / "test" / "b.csv")[1].tolist() == [0, 1, 2]


def test_the_plugin_in_process_through_the_cli(tracks, tmp_path):
    saved = tmp_path / "ctrv.npz"
    with plugins_for_test(plugin) as plugins:
        assert {"ctrv", "constant-velocity"} <= set(plugins.names("predictor"))
        result = CliRunner().invoke(
            cli,
            [
                "eval",
                "--predictor",
                "ctrv",
                "--dataset",
                "csv-tracks",
                "--data",
                str(tracks),
                "--horizon",
                "1s",
                "--metrics",
                "ade,gap-error,within-car-length",
                "--json",
                "--save-samples",
                str(saved),
            ],
        )
        assert result.exit_code == 0, result.output
        report = json.loads(result.stdout)
        assert report["n_windows"] == 16 and report["units"]["gap-error"] == "ft"
        assert report["metrics"]["ade"] < 1e-6 and report["metrics"]["gap-error"] < 1e-6  # straight, constant speed: CTRV is exact
        curve = CliRunner().invoke(cli, ["miss-curve", str(saved), "--thresholds", "1"])
        assert curve.exit_code == 0 and curve.stdout.split()[-1] == "0.0000"
        info = CliRunner().invoke(cli, ["data", "info", "--dataset", "csv-tracks", "--data", str(tracks), "--json"])
        assert json.loads(info.stdout)["splits"]["val"]["files"] == 2
