import numpy as np
import pytest

from followme_core import ShapeError, ValueCheckError
from followme_plugins.metrics.ade_fde import BestOfKADE, BestOfKFDE, best_of_k_ade, best_of_k_fde


def hand_case():
    truth = np.zeros((1, 2, 2))
    samples = np.array(
        [
            [
                [[3.0, 4.0], [3.0, 4.0]],  # errors 5, 5: ADE 5, FDE 5
                [[0.0, 1.0], [0.0, 9.0]],  # errors 1, 9: ADE 5, FDE 9
                [[6.0, 8.0], [0.0, 2.0]],
            ]
        ]
    )  # errors 10, 2: ADE 6, FDE 2
    return samples, truth


def test_best_of_k_picks_the_best_sample_separately_for_ade_and_fde():
    samples, truth = hand_case()
    assert best_of_k_ade(samples, truth).tolist() == [5.0]
    assert best_of_k_fde(samples, truth).tolist() == [2.0]


def test_metric_classes_average_over_windows_across_updates():
    samples, truth = hand_case()
    ade, fde = BestOfKADE(), BestOfKFDE()
    for metric in (ade, fde):
        metric(samples, truth)
        metric(samples[:, :1], truth)  # one sample only: ADE 5, FDE 5
    assert ade.compute() == pytest.approx(5.0)
    assert fde.compute() == pytest.approx(3.5)
    ade.reset()
    assert np.isnan(ade.compute())


def test_metric_rejects_bad_input():
    samples, truth = hand_case()
    with pytest.raises(ShapeError, match=r"truth: dimension 1 \(T\) is 3"):
        BestOfKADE()(samples, np.zeros((1, 3, 2)))
    samples[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueCheckError, match="samples"):
        BestOfKADE()(samples, truth)
