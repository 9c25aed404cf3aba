"""``followme score FILE.npz``: scores, JSON, metric choice and one-line errors for malformed files."""

import io
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from followme_cli.main import cli


def run(*args):
    return CliRunner().invoke(cli, ["score", *map(str, args)])


def predictions(windows=5, k=20, steps=6, seed=0):
    rng = np.random.default_rng(seed)
    gt = np.cumsum(rng.normal(4.0, 1.0, (windows, steps, 2)), axis=1)
    return gt, gt[:, None] + rng.normal(0.0, 2.0, (windows, k, steps, 2))


@pytest.fixture
def good_file(tmp_path):
    gt, samples = predictions()
    path = tmp_path / "preds.npz"
    np.savez(path, gt=gt, samples=samples, obs=np.zeros((5, 10, 2)))
    return path


def last_line(result):
    return result.stderr.strip().splitlines()[-1]


def test_table_lists_every_metric_with_fit_success(good_file):
    result = run(good_file)
    assert result.exit_code == 0, result.output
    assert "5 windows, K=20 samples, 6 future steps" in result.stdout
    for name in ("ade", "fde", "amd", "amv", "kde-nll"):
        assert any(line.split()[0] == name for line in result.stdout.splitlines()[2:]), name


def test_json_with_chosen_metrics(good_file):
    result = run(good_file, "--metrics", "ade,amd,kde-nll", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert list(report["metrics"]) == ["ade", "amd", "kde-nll"]
    assert (report["n_windows"], report["num_samples"], report["pred_len"]) == (5, 20, 6)
    assert report["metrics"]["amd"]["fit_success"] == 1.0 and np.isfinite(report["metrics"]["amd"]["value"])
    gt, samples = predictions()
    best = np.linalg.norm(samples - gt[:, None], axis=-1).mean(-1).min(-1).mean()
    assert report["metrics"]["ade"] == pytest.approx(best)


def test_unknown_metric_lists_the_available_ones(good_file):
    result = run(good_file, "--metrics", "ade,nope")
    assert result.exit_code == 1
    assert last_line(result).startswith(
        "Error: unknown metric(s) nope; available: ade, along-track-error, amd, amv, cross-track-error, fde, kde-nll"
    )


def write(tmp_path, **arrays):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "arrays, message",
    [
        (lambda gt, s: {"gt": gt}, "missing array(s) samples; it holds: gt"),
        (lambda gt, s: {"gt": gt[:4], "samples": s}, "gt: dimension 0 (B) is 4, but B is 5 elsewhere"),
        (lambda gt, s: {"gt": gt[:, :3], "samples": s}, "gt: dimension 1 (T) is 3, but T is 6 elsewhere"),
        (lambda gt, s: {"gt": gt, "samples": s[..., 0]}, "samples: expected 4 dimensions"),
        (lambda gt, s: {"gt": np.where(gt > 10, np.nan, gt), "samples": s}, "gt:"),
        (lambda gt, s: {"gt": gt, "samples": s[:, :0]}, "hold no windows, samples or steps"),
    ],
)
def test_malformed_files_are_one_line_errors(tmp_path, arrays, message):
    path = write(tmp_path, **arrays(*predictions()))
    result = run(path)
    assert result.exit_code == 1, result.output
    assert message in last_line(result) and "Traceback" not in result.output


def test_nan_samples_are_named(tmp_path):
    gt, samples = predictions()
    samples[2, 3, 1, 0] = np.nan
    result = run(write(tmp_path, gt=gt, samples=samples))
    assert result.exit_code == 1
    assert "samples: 1 non-finite value(s) (NaN or inf), first at index (2, 3, 1, 0)" in last_line(result)


def test_truncated_unreadable_and_missing_files(tmp_path, good_file):
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good_file.read_bytes()[:-200])
    text = tmp_path / "notes.npz"
    text.write_text("not numpy at all")
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    for path, message in [
        (truncated, "truncated or corrupt .npz archive"),
        (text, "a text file, not a NumPy .npz archive"),
        (single, "not an .npz archive"),
        (tmp_path / "absent.npz", "no such file"),
    ]:
        result = run(path)
        assert result.exit_code == 1, (path, result.output)
        assert message in last_line(result) and "Traceback" not in result.output


def test_pickled_arrays_are_refused(tmp_path):
    gt, samples = predictions()
    path = write(tmp_path, gt=gt, samples=samples.astype(object))
    result = run(path)
    assert result.exit_code == 1
    assert "array 'samples' holds Python objects (dtype object); expected a float array" in last_line(result)
    assert "truncated" not in last_line(result) and "allow_pickle" not in last_line(result)


def test_identical_samples_score_with_failures_reported_and_nan_as_null(tmp_path):
    gt, samples = predictions()
    samples[:] = samples[:, :1]
    result = run(write(tmp_path, gt=gt, samples=samples), "--metrics", "amd,kde-nll", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["metrics"]["amd"]["value"] is None and report["metrics"]["amd"]["fit_success"] == 0.0
    assert report["metrics"]["amd"]["failed_degenerate_samples"] == 1.0
    assert report["metrics"]["kde-nll"]["value"] is None
    assert report["metrics"]["kde-nll"]["failed_singular_covariance"] == 1.0


@pytest.mark.parametrize(
    "key, convert, message",
    [
        ("samples", lambda a: a > 0, r"samples: bool values \(dtype bool\)"),
        ("samples", lambda a: a + 1j, r"samples: complex values \(dtype complex128\)"),
        ("gt", lambda a: a.astype(complex), r"gt: complex values"),
        ("gt", lambda a: np.round(a).astype(np.int64), r"gt: integer values \(dtype int64\)"),
        ("samples", lambda a: a.astype(np.float16), r"samples: dtype float16 rounds positions"),
    ],
)
def test_samples_and_truth_must_be_real_floating_point(tmp_path, key, convert, message):
    gt, samples = predictions()
    arrays = {"gt": gt, "samples": samples}
    arrays[key] = convert(arrays[key])
    np.savez(tmp_path / "p.npz", **arrays)
    result = run(tmp_path / "p.npz", "--metrics", "ade")
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert last_line(result).startswith("Error: ") and re.search(message, last_line(result)), last_line(result)


def test_an_npz_claiming_more_memory_than_the_limit_is_refused_before_decompressing(tmp_path, monkeypatch):
    import time
    import zipfile

    # A header claiming a [1000000, 20, 80, 2] float64 array (24 GiB) over a few bytes of data.
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (1_000_000, 20, 80, 2)})
    with zipfile.ZipFile(tmp_path / "claims.npz", "w") as archive:
        archive.writestr("samples.npy", header.getvalue() + b"\0" * 64)
        archive.writestr("gt.npy", header.getvalue())
    started = time.perf_counter()
    result = run(tmp_path / "claims.npz")
    assert result.exit_code == 1 and time.perf_counter() - started < 5
    assert re.search(
        r"claims\.npz: its arrays \(gt 23\.8 GiB, samples 23\.8 GiB\) needs about .* over the memory limit of", last_line(result)
    )
    # A compressible file (zeros) that fits the file system but not the limit.
    monkeypatch.setenv("FOLLOWME_MEMORY_LIMIT", "8M")
    np.savez_compressed(tmp_path / "zeros.npz", gt=np.zeros((12000, 40, 2)), samples=np.zeros((12000, 1, 40, 2)))
    assert (tmp_path / "zeros.npz").stat().st_size < 100_000
    result = run(tmp_path / "zeros.npz")
    assert result.exit_code == 1 and "over the memory limit of 8.0 MiB (FOLLOWME_MEMORY_LIMIT" in last_line(result)
