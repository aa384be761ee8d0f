"""The standard-size run (10 minutes of each scenario, four recordings, two workers) holds up over every
recording: physics in range and reproducible across worker counts. Slow: run with ``-m slow``."""

from __future__ import annotations

import filecmp
from pathlib import Path

import pytest

from mtpgo.data.readers import read_recordings
from mtpgo.data.report import recording_stats
from mtpgo.data.synth import SCENARIOS, synthesize

DATASET = {"highway": "highd", "roundabout": "round"}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_ten_minutes(name: str, tmp_path: Path) -> None:
    summaries = synthesize(SCENARIOS[name], 10.0, 3, tmp_path / "a", recordings=4, workers=2)
    assert [s.num_frames for s in summaries] == [3750] * 4
    for rec in read_recordings(tmp_path / "a", DATASET[name]):
        st = recording_stats(rec, frame_step=2)
        assert st.lat_speed_max < 2.0 and st.accel_p99 < 3.0 and st.overlaps == 0
        assert st.max_jump_m <= st.speed_max / 25.0 + 0.05 and st.pos_vel_mismatch_p99 < 0.05
        if name == "roundabout":
            assert st.yaw_rate_max < 1.2
    # one worker writes the same bytes as two
    synthesize(SCENARIOS[name], 10.0, 3, tmp_path / "b", recordings=4, workers=1)
    names = sorted(p.name for p in (tmp_path / "a" / "data").iterdir())
    _, mismatch, errors = filecmp.cmpfiles(
        tmp_path / "a" / "data", tmp_path / "b" / "data", names, shallow=False
    )
    assert not mismatch and not errors
