"""The window cache: an entry changed in place is rebuilt, not used."""

from __future__ import annotations

import numpy as np

from followme_plugins.datasets.synthetic import write_highway_tracks
from followme_plugins.datasets.tracks import TracksDataset


def test_an_entry_overwritten_in_place_is_rebuilt(tmp_path, capsys):
    root = write_highway_tracks(tmp_path / "highway", recordings=(1, 1, 1), duration_s=20.0, lanes=1, vehicles_per_lane=3)
    fresh = TracksDataset(root, cache_dir=tmp_path / "cache").windows("test", "3s").batch
    expected = np.array(fresh.obs)
    (entry,) = [p for p in (tmp_path / "cache" / "windows").iterdir() if p.is_dir()]
    obs = entry / "obs.npy"
    size = obs.stat().st_size
    with open(obs, "r+b") as handle:  # 4 KB of the array overwritten, size unchanged
        handle.seek(obs.stat().st_size // 2)
        handle.write(np.full(512, 1e6).tobytes())
    assert obs.stat().st_size == size and not np.array_equal(np.load(obs), expected)
    again = TracksDataset(root, cache_dir=tmp_path / "cache").windows("test", "3s").batch
    assert "rebuilding damaged cache" in capsys.readouterr().err
    np.testing.assert_array_equal(again.obs, expected)
