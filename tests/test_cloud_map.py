"""benchmarks/cloud_map.py end to end on one short road: passes → reports → ARSCA → the map → the car."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def cloud_map():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import cloud_map
    return cloud_map


def test_passes_over_one_road_make_a_map_of_its_anomalies_that_the_car_uses(cloud_map, capsys):
    # 8 passes, 4 a day: the ARSCA defaults promote a cluster at 8 reports over 2 days. Road 505: one
    # whose test pass, without the map, misses an anomaly the other cars found
    assert cloud_map.main(["--roads", "1", "--passes", "8", "--per-day", "4", "--tests", "1", "--duration", "40",
                           "--known-threshold", "0.2", "--seed0", "505"]) == 0
    out = capsys.readouterr().out
    m = re.search(r"map: (\d+) main clusters: (\d+) within 8 m of one of the (\d+) true anomalies", out)
    assert m, out
    clusters, true, anomalies = map(int, m.groups())
    assert 0 < clusters and true >= clusters - 1 and anomalies >= true
    recall = [float(x) for x in re.findall(r"recall (\d\.\d+)", out)]
    assert len(recall) == 2 and recall[1] > recall[0]
    m = re.search(r"accepted at a cluster only: (\d+)", out)
    assert m and int(m.group(1)) > 0


@pytest.mark.parametrize("argv", [["--roads", "0"], ["--passes", "0"], ["--off", "1"], ["--duration", "10"],
                                  ["--known-threshold", "x"], ["--known-threshold", "0"], ["--feedback", "1"],
                                  ["--jobs", "0"]])
def test_cloud_map_refuses_bad_arguments(cloud_map, argv, capsys):
    with pytest.raises(SystemExit) as e:
        cloud_map.main(argv)
    assert e.value.code == 2 and "--" in capsys.readouterr().err
