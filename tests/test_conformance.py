"""Every built-in predictor, sampler and metric passes the suite offered to plugin authors."""

from pathlib import Path

import numpy as np
import pytest

from followme_core import CheckpointError, Metric, TrainablePredictor, TrainConfig, check_samples
from followme_core.plugin_system.manager import FollowMePlugins
from followme_core.testing import check_metric, check_predictor, check_sampler, example_batch, following_batch
from followme_plugins.predictors.kalman import KalmanPredictor

BUILTINS = FollowMePlugins(load_entrypoints=False)
SHIPPED_KALMAN_3S = Path(__file__).resolve().parents[1] / "models_onnx" / "kalman-3s.onnx"


def usable_predictor(name, tmp_path):
    """The built-in predictor ready to predict: a shipped model for onnx, one short epoch of its
    own trainer for a predictor that must be trained first; windows with the lead's plan for one that needs it."""
    if name == "onnx":
        return BUILTINS.create("predictor", name, model=SHIPPED_KALMAN_3S), example_batch(pred_len=30)
    predictor = BUILTINS.create("predictor", name)
    windows = following_batch if predictor.plan_form else example_batch
    batch = windows()
    try:
        predictor.predict(batch, 1)
    except CheckpointError:
        assert isinstance(predictor, TrainablePredictor), f"{name} refuses to predict but cannot be trained"
        pytest.importorskip("torch", reason=f"{name} needs torch to train")
        predictor.fit(windows(12, seed=1), windows(4, seed=2), config=TrainConfig(tmp_path, "1s", epochs=1))
    return predictor, batch


@pytest.mark.parametrize("name", BUILTINS.names("predictor"))
def test_builtin_predictor_conforms(name, tmp_path):
    check_predictor(*usable_predictor(name, tmp_path))


@pytest.mark.parametrize("name", BUILTINS.names("metric"))
def test_builtin_metric_conforms(name):
    check_metric(lambda: BUILTINS.create("metric", name))


def test_builtin_sampler_conforms():
    batch = example_batch()
    check_sampler(BUILTINS.create("sampler", "linear-gaussian"), KalmanPredictor().forecast(batch), batch)


def test_conformance_catches_a_predictor_returning_displacements():
    class Displacements(KalmanPredictor):
        name = "displacements"

        def predict(self, batch, num_samples=20, seed=0):
            return super().predict(batch, num_samples, seed) - batch.last_ego_position[:, None, None]

    with pytest.raises(AssertionError, match="absolute positions in feet"):
        check_predictor(Displacements())


def test_conformance_catches_a_predictor_that_reads_padding():
    class ReadsPadding(KalmanPredictor):
        name = "reads-padding"

        def predict(self, batch, num_samples=20, seed=0):
            return super().predict(batch, num_samples, seed) + batch.obs.shape[2]

    with pytest.raises(AssertionError, match="padded|other windows"):
        check_predictor(ReadsPadding())


class MeanOfBatchMeans(Metric):
    """Averages per-batch means: right only when every batch has the same size."""

    name = "mean-of-means"

    def __init__(self):
        super().__init__()
        self.add_state("means", [])

    def update(self, samples, truth):
        check_samples(samples, truth)
        self.means.append(float(np.linalg.norm(samples - truth[:, None], axis=-1).mean()))

    def compute(self):
        return float(np.mean(self.means))


class UncheckedADE(Metric):
    """Broadcasts whatever it is given: no input checks in update."""

    name = "unchecked"

    def __init__(self):
        super().__init__()
        self.add_state("total", 0.0)
        self.add_state("count", 0)

    def update(self, samples, truth):
        self.total += float(np.linalg.norm(samples[:, :, -1] - truth[:, None, -1], axis=-1).sum())
        self.count += samples.shape[0] * samples.shape[1]

    def compute(self):
        return self.total / self.count


class StateOutsideAddState(Metric):
    """Keeps its distances in a list that reset() does not know about."""

    name = "hidden-state"

    def __init__(self):
        super().__init__()
        self.distances = []

    def update(self, samples, truth):
        check_samples(samples, truth)
        self.distances.extend(np.linalg.norm(samples - truth[:, None], axis=-1).mean((1, 2)).tolist())

    def compute(self):
        return float(np.mean(self.distances))


def test_conformance_catches_a_metric_averaging_per_batch_means():
    with pytest.raises(AssertionError, match="averages per-batch means"):
        check_metric(MeanOfBatchMeans)


def test_conformance_catches_a_metric_without_input_checks():
    """A check 0.2.0 added: a DeprecationWarning, pointing at the caller, until 0.3.0 makes it fail."""
    with pytest.warns(
        DeprecationWarning, match=r"update\(\) given truth of another (length|batch size) .*fails here from followme 0\.3\.0"
    ) as caught:
        check_metric(UncheckedADE)
    assert caught[0].filename == __file__


def test_conformance_catches_state_kept_outside_add_state():
    with pytest.raises(AssertionError, match="'distances'.*outside add_state"):
        check_metric(StateOutsideAddState)


def test_conformance_reports_a_predictor_reading_padding_as_such():
    class CountsRows(KalmanPredictor):
        name = "counts-rows"

        def predict(self, batch, num_samples=20, seed=0):
            return super().predict(batch, num_samples, seed) + 0.01 * batch.obs.shape[2]

    with pytest.raises(AssertionError, match="padded .*rows changed the prediction") as caught:
        check_predictor(CountsRows())
    assert "other windows" not in str(caught.value)


def test_conformance_still_catches_a_predictor_depending_on_its_batch():
    class BatchMean(KalmanPredictor):
        name = "batch-mean"

        def predict(self, batch, num_samples=20, seed=0):
            samples = super().predict(batch, num_samples, seed)
            return samples + 0.01 * batch.obs[:, -1, 0].mean(0)

    with pytest.raises(AssertionError, match="depend on the other windows in its batch"):
        check_predictor(BatchMean())


def test_conformance_names_a_predictor_returning_a_list():
    class ReturnsList(KalmanPredictor):
        name = "returns-list"

        def predict(self, batch, num_samples=20, seed=0):
            return super().predict(batch, num_samples, seed).tolist()

    with pytest.raises(AssertionError, match="returned a list, expected a numpy array"):
        check_predictor(ReturnsList())


def test_builtin_predictors_declare_the_contracts_they_meet():
    from followme_core.interfaces import AnalysablePredictor, ExportablePredictor, SamplingPredictor

    kinds = {
        name: {
            c.__name__
            for c in (ExportablePredictor, AnalysablePredictor, SamplingPredictor)
            if isinstance(BUILTINS.create("predictor", name), c)
        }
        for name in ("kalman", "stgcnn", "social-stgcnn", "constant-velocity")
    }
    assert kinds == {
        "kalman": {"ExportablePredictor", "SamplingPredictor"},
        "stgcnn": {"ExportablePredictor", "AnalysablePredictor"},
        "social-stgcnn": {"ExportablePredictor", "SamplingPredictor"},
        "constant-velocity": set(),
    }


def test_a_sampling_predictor_checks_its_samplers_distribution_type():
    from followme_core.errors import PluginError

    predictor, batch = KalmanPredictor(), example_batch()
    assert predictor.sampler is predictor.sampler and predictor.sampler.name == "linear-gaussian"
    predictor.use_sampler("bivariate-gaussian")
    with pytest.raises(PluginError, match="draws from BivariateGaussianForecast, but predictor 'kalman' forecasts LinearGaussianForecast"):
        predictor.predict(batch)
