"""Every built-in predictor, sampler and metric passes the suite offered to plugin authors."""

from pathlib import Path

import pytest

from followme_core import CheckpointError, TrainablePredictor, TrainConfig
from followme_core.plugin_system.manager import FollowMePlugins
from followme_core.testing import check_metric, check_predictor, check_sampler, example_batch
from followme_plugins.predictors.kalman import KalmanPredictor

BUILTINS = FollowMePlugins(load_entrypoints=False)
SHIPPED_KALMAN_3S = Path(__file__).resolve().parents[1] / "models_onnx" / "kalman-3s.onnx"


def usable_predictor(name, tmp_path):
    """The built-in predictor ready to predict: a shipped model for onnx, one short epoch of its
    own trainer for a predictor that must be trained first."""
    if name == "onnx":
        return BUILTINS.create("predictor", name, model=SHIPPED_KALMAN_3S), example_batch(pred_len=30)
    predictor, batch = BUILTINS.create("predictor", name), example_batch()
    try:
        predictor.predict(batch, 1)
    except CheckpointError:
        assert isinstance(predictor, TrainablePredictor), f"{name} refuses to predict but cannot be trained"
        pytest.importorskip("torch", reason=f"{name} needs torch to train")
        predictor.fit(example_batch(12, seed=1), example_batch(4, seed=2), config=TrainConfig(tmp_path, "1s", epochs=1))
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
