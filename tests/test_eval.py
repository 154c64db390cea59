"""`sweeploc eval`: metrics on hand-worked examples, the variant parser, and a tiny evaluation."""

import json
import shutil

import numpy as np
import pytest
from helpers import one_error_line, run_cli

from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.evaluate.dataset_reader import load_dataset
from sweeploc_cli.evaluate.metrics import (
    identification_accuracy,
    keyframe_precision_recall,
    lcs_length,
    summarise,
)
from sweeploc_cli.evaluate.variants import PAPER_VARIANTS, parse_variant
from sweeploc_cli.models.site import load_site
from sweeploc_cli.paths import safe_file_name
from sweeploc_cli.sim.clip import SimParams
from sweeploc_cli.sim.dataset_writer import make_dataset

ORACLE = ("--stage", "detect=oracle", "--stage", "track=iou")

# -- metrics ---------------------------------------------------------------------------------


def test_lcs_on_hand_worked_sequences():
    assert lcs_length(list("ABCBDAB"), list("BDCABA")) == 4  # BCBA (CLRS 15.4)
    assert lcs_length([], ["a"]) == 0
    assert lcs_length(["a", "b"], ["b", "a"]) == 1
    # truth a b c d; found a x c d d: LCS a c d = 3 of 4
    assert identification_accuracy(["a", "b", "c", "d"], ["a", "x", "c", "d", "d"]) == 0.75
    assert identification_accuracy([], ["a"]) is None
    assert identification_accuracy(None, ["a"]) is None


def _board(landmark, x, y, w=20, h=14, visible=1.0):
    return {"landmark": landmark, "box_xywh": [x, y, w, h], "visible_fraction": visible}


def test_keyframe_precision_and_recall_by_hand():
    frames = [
        {"index": 0, "landmarks": [_board("a", 10, 10), _board("b", 100, 10)]},
        {"index": 5, "landmarks": [_board("c", 50, 50), _board("tiny", 0, 0, 8, 4)]},
        {"index": 9, "landmarks": [_board("hidden", 70, 70, visible=0.3)]},
    ]
    observations = [
        {"key_frame": 0, "box_xywh": [12, 11, 16, 8]},  # a: centre (20, 15) inside a's box
        {"key_frame": 0, "box_xywh": [11, 10, 18, 10]},  # a again: counts once in tp
        {"key_frame": 5, "box_xywh": [200, 200, 10, 10]},  # nothing there: a false key frame
        {"key_frame": 5, "box_xywh": [0, 0, 8, 4]},  # the 8x4 board: a hit, not in T
    ]
    precision, recall = keyframe_precision_recall(observations, frames)
    # tp = {a, tiny} -> 2 of N = 4 key frames; T = {a, b, c} (tiny < 12 px, hidden < 0.5)
    assert precision == pytest.approx(2 / 4)
    assert recall == pytest.approx(1 / 3)
    # a video shrunk to half size as it was read: its boxes are scaled back to truth pixels
    on_b = [{"key_frame": 0, "box_xywh": [51, 5.5, 8, 4]}]  # b's box (102, 11, 16, 8) halved
    assert keyframe_precision_recall(on_b, frames, scale=1.0)[0] == 0.0
    assert keyframe_precision_recall(on_b, frames, scale=0.5)[0] == 1.0
    assert keyframe_precision_recall(observations, None) == (None, None)
    assert keyframe_precision_recall([], frames)[0] is None


def test_summary_skips_metrics_the_truth_cannot_support():
    rows = [
        {"error": None, "success": True, "error_m": 1.0, "crb_m": 2.0, "landmarks_used": 3,
         "identification": None, "keyframe_precision": None, "keyframe_recall": None,
         "stage_s": {"detect": 1.0}},
        {"error": None, "success": True, "error_m": 3.0, "crb_m": None, "landmarks_used": 2,
         "identification": None, "keyframe_precision": None, "keyframe_recall": None,
         "stage_s": {"detect": 3.0}},
        {"error": None, "success": False, "error_m": None, "crb_m": None, "landmarks_used": 0,
         "identification": None, "keyframe_precision": None, "keyframe_recall": None,
         "stage_s": {"detect": 2.0}},
        {"error": "video is corrupt"},
    ]  # fmt: skip
    s = summarise(rows)
    assert s["queries"] == 3 and s["failed_queries"] == 1 and s["localized"] == 2
    assert s["mean_error_m"] == 2.0 and s["median_error_m"] == 2.0
    assert s["success_rate"] == pytest.approx(2 / 3, abs=1e-4)
    assert s["identification_accuracy"] is None and s["keyframe_recall"] is None
    assert s["error_to_crb_mean"] == 0.5 and s["landmarks_used_mean"] == 2.5
    assert s["stage_median_s"] == {"detect": 2.0}
    # recall at distance over the 3 queries that ran: errors 1 and 3 m, one not localized
    assert s["within_m"] == {"0.25": 0.0, "0.5": 0.0, "1": pytest.approx(1 / 3, abs=1e-4),
                             "5": pytest.approx(2 / 3, abs=1e-4)}  # fmt: skip


def test_coverage_counts_the_truths_inside_the_stated_regions():
    from sweeploc_cli.evaluate.metrics import chi2_2, coverage, mahalanobis2

    # an error of (1, 0) m under sigma_x = 0.5 m is 2 sigma: d2 = 4
    assert mahalanobis2([1.0, 0.0], [0.0, 0.0], [[0.25, 0.0], [0.0, 1.0]]) == pytest.approx(4.0)
    # correlated: the error along the long axis of the ellipse counts less
    cov = [[1.0, 0.9], [0.9, 1.0]]
    along, across = (mahalanobis2(e, [0, 0], cov) for e in ([1.0, 1.0], [1.0, -1.0]))
    assert along == pytest.approx(2 / 1.9) and across == pytest.approx(2 / 0.1)
    assert mahalanobis2([1, 0], [0, 0], None) is None
    assert mahalanobis2([1, 0], [0, 0], [[1.0, 2.0], [2.0, 1.0]]) is None  # not a covariance
    assert chi2_2(0.68) == pytest.approx(2.2789, abs=1e-4)  # a 2-D Gaussian's 68% region
    assert chi2_2(0.95) == pytest.approx(5.9915, abs=1e-4)
    assert coverage([0.5, 2.0, 3.0, 7.0]) == {"68": 0.5, "95": 0.75}
    assert coverage([]) == {"68": None, "95": None}
    rows = [{"error": None, "success": True, "error_m": 1.0, "crb_m": None, "landmarks_used": 3,
             "identification": None, "keyframe_precision": None, "keyframe_recall": None,
             "stage_s": {}, "mahalanobis2": d2} for d2 in (0.5, 2.0, 3.0, None)]  # fmt: skip
    s = summarise(rows)
    assert s["coverage"] == {"68": pytest.approx(2 / 3, abs=1e-4), "95": 1.0}
    assert s["coverage_queries"] == 3  # the one without a covariance is left out


def test_gaussian_errors_under_their_own_covariance_are_covered_as_stated():
    from sweeploc_cli.evaluate.metrics import coverage, mahalanobis2

    rng = np.random.default_rng(0)
    cov = np.array([[0.4, 0.15], [0.15, 0.2]])
    errors = rng.multivariate_normal([0, 0], cov, 4000)
    d2 = [mahalanobis2(e, [0, 0], cov) for e in errors]
    observed = coverage(d2, levels=(0.5, 0.68, 0.95))
    assert observed == {k: pytest.approx(v, abs=0.02) for k, v in
                        {"50": 0.5, "68": 0.68, "95": 0.95}.items()}  # fmt: skip
    # heavy-tailed (2-D Student t, 1.5 degrees of freedom) errors: the Gaussian regions hold
    # too few, the t regions the stated share
    dof = 1.5
    heavy = errors / np.sqrt(rng.chisquare(dof, len(errors)) / dof)[:, None]
    d2 = [mahalanobis2(e, [0, 0], cov) for e in heavy]
    assert coverage(d2)["95"] < 0.85
    assert coverage(d2, [dof] * len(d2)) == {"68": pytest.approx(0.68, abs=0.02),
                                             "95": pytest.approx(0.95, abs=0.02)}  # fmt: skip


# -- variants --------------------------------------------------------------------------------


def test_variant_parser():
    v = parse_variant("strict:detect=cnn,detect.delta=0.7, filter=argmax")
    assert v.name == "strict"
    assert v.choices == {"detect": "cnn", "filter": "argmax"}
    assert v.settings == {"detect": {"delta": 0.7}}
    assert parse_variant(v.spec()) == v
    assert parse_variant("s:detect.schedule=every").settings == {"detect": {"schedule": "every"}}
    for bad, says in [
        ("nocolon", "expected NAME:KIND=IMPL"),
        ("x:", "expected NAME:KIND=IMPL"),
        ("x:colour=red", "unknown stage kind 'colour'"),
        ("x:filter", "is not KIND=IMPL"),
        ("x:filter=hmm,filter=argmax", "chosen twice"),
        ("bad name:filter=hmm", "the name must be"),
        ("x:detect.=1", "names no setting"),
    ]:
        with pytest.raises(InputError, match=says):
            parse_variant(bad)
    names = [v.name for v in PAPER_VARIANTS]
    assert names == ["sweeploc", "wo-seq-id", "wo-opt", "sextant", "movips", "robust", "joint"]


# -- data sets and the command ---------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, built_tiny_site):
    out = tmp_path_factory.mktemp("data") / "two"
    params = SimParams(size=(320, 240), duration_s=3.0, sweep_deg=300)
    make_dataset(load_site(built_tiny_site), out, 2, seed=3, base=params)
    return out


def _copy(dataset, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    return copy


def test_two_query_eval_writes_every_metric_and_a_cdf(dataset, built_tiny_site, tmp_path):
    report_dir = tmp_path / "report"
    result = run_cli(
        "eval", dataset, "--site", built_tiny_site, *ORACLE, "--jobs", "2", "--report", report_dir,
        "--variant", "hmm:filter=hmm", "--variant", "argmax:filter=argmax,locate=mean",
        "--plots", "all",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    report = json.loads((report_dir / "report.json").read_text())
    assert report["schema"] == "sweeploc.report" and report["schema_version"] == 1
    assert set(report["variants"]) == {"hmm", "argmax"}
    for metrics in report["variants"].values():
        assert metrics["queries"] == 2
        for key in (
            "mean_error_m", "median_error_m", "p80_error_m", "p90_error_m", "success_rate",
            "identification_accuracy", "keyframe_precision", "keyframe_recall",
            "landmarks_used_mean", "error_to_crb_mean",
        ):  # fmt: skip
            assert isinstance(metrics[key], float), (key, metrics[key])
        assert set(metrics["stage_median_s"]) == {"detect", "track", "identify", "filter", "locate"}
    assert report["variants"]["argmax"]["stages"]["locate"] == "mean"
    assert set(report["queries"]) == {"q000", "q001"}
    png = (report_dir / "error_cdf.png").read_bytes()
    assert png.startswith(b"\x89PNG")
    assert (report_dir / "reliability.png").read_bytes().startswith(b"\x89PNG")
    for metrics in report["variants"].values():  # both locators report a covariance
        assert set(metrics["coverage"]) == {"68", "95"} and metrics["coverage_queries"] >= 1
    plans = sorted(p.name for p in (report_dir / "plots").glob("*.png"))
    assert plans == ["q000-argmax.png", "q000-hmm.png", "q001-argmax.png", "q001-hmm.png"]
    assert "hmm" in result.stdout and "report:" in result.stdout

    # a second run reuses every cached stage artifact (resuming after an interruption)
    again = run_cli(
        "eval", dataset, "--site", built_tiny_site, *ORACLE, "--jobs", "1", "--report", report_dir,
        "--variant", "hmm:filter=hmm", "--json", "--plots", "none",
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    second = json.loads(again.stdout)
    assert second["variants"]["hmm"]["mean_error_m"] == report["variants"]["hmm"]["mean_error_m"]
    manifests = list((report_dir / "runs" / "q000").rglob("manifest.json"))
    assert len(manifests) == 5 + 2  # hmm's five stages, argmax's own filter and locate


def test_bad_queries_are_reported_and_the_rest_evaluates(dataset, built_tiny_site, tmp_path):
    data = _copy(dataset, tmp_path)
    index = json.loads((data / "dataset.json").read_text())
    (data / "q000" / "video.mp4").write_bytes(b"not a video")  # corrupt
    shutil.copytree(data / "q001", data / "q002")
    truth = json.loads((data / "q002" / "truth.json").read_text())
    truth["position_xy_m"] = [500.0, 500.0]  # outside the site
    (data / "q002" / "truth.json").write_text(json.dumps(truth))
    index["queries"] += [
        {**index["queries"][1], "id": "q002", "path": "q002"},
        {"id": "q003", "path": "q003"},  # missing folder
    ]
    (data / "dataset.json").write_text(json.dumps(index))

    report_dir = tmp_path / "r"
    result = run_cli(
        "eval", data, "--site", built_tiny_site, *ORACLE, "--jobs", "1", "--report", report_dir,
        "--variant", "ok:filter=hmm", "--variant", "unknown:filter=nope",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    report = json.loads((report_dir / "report.json").read_text())
    reasons = {f["id"]: f["reason"] for f in report["failed_queries"]}
    assert set(reasons) == {"q000", "q002", "q003"}
    assert "outside the site" in reasons["q002"]
    assert "missing" in reasons["q003"]
    assert "q000" in reasons and reasons["q000"]
    assert report["variants"]["ok"]["queries"] == 1  # q001 still evaluated
    assert report["dataset"]["queries_evaluated"] == 1
    assert report["skipped_variants"][0]["spec"] == "unknown:filter=nope"
    assert "3 of 4 queries failed" in result.stderr
    assert "unknown filter stage 'nope'" in result.stderr
    assert not list(report_dir.rglob(".*.tmp")) and not list(report_dir.rglob(".q*"))


def test_position_only_truth_still_evaluates(dataset, built_tiny_site, tmp_path):
    """A recorded data set knows only positions; here `truth` names such a file (the oracle
    still reads the full truth.json beside the video)."""
    data = _copy(dataset, tmp_path)
    index = json.loads((data / "dataset.json").read_text())
    for entry in index["queries"]:
        truth = json.loads((data / entry["path"] / "truth.json").read_text())
        position = {"position_xy_m": truth["position_xy_m"]}
        (data / entry["path"] / "position.json").write_text(json.dumps(position))
        entry["truth"] = "position.json"
    (data / "dataset.json").write_text(json.dumps(index))
    loaded = load_dataset(data, load_site(built_tiny_site))
    assert all(q.problem is None and q.truth.frames is None for q in loaded.queries)
    result = run_cli(
        "eval", data, "--site", built_tiny_site, *ORACLE, "--jobs", "1", "--report", tmp_path / "r",
        "--json", "--plots", "none",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    metrics = json.loads(result.stdout)["variants"]["default"]
    assert metrics["queries"] == 2 and metrics["mean_error_m"] is not None
    for key in ("identification_accuracy", "keyframe_precision", "keyframe_recall"):
        assert metrics[key] is None, key


def test_dataset_level_problems_are_one_line(tmp_path, built_tiny_site):
    result = run_cli("eval", tmp_path, "--site", built_tiny_site)
    assert result.returncode == 2
    assert "dataset.json is missing" in result.stderr and "Traceback" not in result.stderr
    (tmp_path / "dataset.json").write_text("{")
    result = run_cli("eval", tmp_path, "--site", built_tiny_site)
    assert result.returncode == 2 and "not readable JSON" in result.stderr


def test_malformed_truth_is_a_query_problem_not_a_crash(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    (data / "q000" / "truth.json").write_text(json.dumps({"position_xy_m": [1, 2], "camera": [1]}))
    (data / "q001" / "truth.json").write_text("[1, 2]")
    index = json.loads((data / "dataset.json").read_text())
    index["queries"].append(dict(index["queries"][0]))  # q000 listed twice
    (data / "dataset.json").write_text(json.dumps(index))
    queries = load_dataset(data).queries
    assert "truth.json is unusable" in queries[0].problem
    assert "not a JSON object" in queries[1].problem
    assert queries[2].id == "q000" and "listed twice" in queries[2].problem


def test_an_id_listed_twice_is_counted_once(dataset, built_tiny_site, tmp_path):
    """Issue 12, finding 6: the second entry fails, the first still counts as evaluated."""
    data = _copy(dataset, tmp_path / "in")
    index = json.loads((data / "dataset.json").read_text())
    index["queries"] = [index["queries"][0], dict(index["queries"][0])]
    (data / "dataset.json").write_text(json.dumps(index))
    report_dir = tmp_path / "report"
    result = run_cli(
        "eval", data, "--site", built_tiny_site, *ORACLE, "--jobs", "1", "--report", report_dir,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "1 evaluated" in result.stderr and "-1" not in result.stderr
    report = json.loads((report_dir / "report.json").read_text())
    assert report["dataset"] == {**report["dataset"], "queries_listed": 2, "queries_evaluated": 1}
    [failed] = report["failed_queries"]
    assert "listed twice" in failed["reason"]
    assert report["variants"]["default"]["queries"] == 1


def test_truth_readers_are_skipped_once_on_a_hand_recorded_data_set(
    dataset, sift_tiny_site, tmp_path
):
    """Issue 12, finding 14: truths with positions only (as a person records them) cannot
    feed detect=oracle or Sextant's confirm=truth: each such variant is skipped once with the
    reason, not failed on every query; the others run."""
    data = _copy(dataset, tmp_path / "in")
    for truth in data.glob("*/truth.json"):
        position = json.loads(truth.read_text())["position_xy_m"]
        truth.write_text(json.dumps({"position_xy_m": position}))
    report_dir = tmp_path / "report"
    result = run_cli(
        "eval", data, "--site", sift_tiny_site, "--jobs", "1", "--report", report_dir,
        "--variant", "sextant:filter=sextant,locate=sextant",
        "--variant", "oracle:detect=oracle,track=iou",
        "--variant", 'top1:filter=sextant,locate=sextant,filter.confirm="top1"',
        "--variant", "sift:detect=sift",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads((report_dir / "report.json").read_text())
    skipped = {entry["spec"].split(":")[0]: entry["reason"] for entry in report["skipped_variants"]}
    assert set(skipped) == {"sextant", "oracle"}
    assert all("positions only" in reason for reason in skipped.values())
    assert report["failed_queries"] == []
    assert set(report["variants"]) == {"top1", "sift"}
    assert all(v["queries"] == 2 for v in report["variants"].values())
    assert result.stderr.count("positions only") == 2


def test_query_ids_and_paths_never_reach_outside_their_folders(dataset, built_tiny_site, tmp_path):
    """Issue 12, findings 2 and 12: an id like ../../evil names files inside the report; a
    query path that leaves the data set folder is refused for that query only."""
    data = _copy(dataset, tmp_path / "in")
    index = json.loads((data / "dataset.json").read_text())
    outside = tmp_path / "outside"
    shutil.copytree(data / "q001", outside)
    evil = "../../../evil"
    shutil.copytree(data / "q001", data / "evil-folder")
    index["queries"] = [
        {"id": evil, "path": "evil-folder"},
        {"id": "q-abs", "path": str(outside)},  # absolute: outside the data set
        {"id": "q-up", "path": "../outside"},
        {"id": "q-file", "path": "q001", "video": "../../outside/video.mp4"},
        {"id": "q001", "path": "q001"},
    ]
    (data / "dataset.json").write_text(json.dumps(index))
    report_dir = tmp_path / "deep" / "er" / "report"
    result = run_cli(
        "eval", data, "--site", built_tiny_site, *ORACLE, "--jobs", "1", "--report", report_dir,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads((report_dir / "report.json").read_text())
    reasons = {f["id"]: f["reason"] for f in report["failed_queries"]}
    assert set(reasons) == {"q-abs", "q-up", "q-file"}
    assert all("outside the data set folder" in r for r in reasons.values())
    assert report["dataset"]["queries_evaluated"] == 2  # the evil id and q001
    assert not (tmp_path / "evil").exists() and not (tmp_path / "deep" / "evil").exists()
    written = {p.name for p in (report_dir / "queries").iterdir()}
    assert written == {"q001.json", safe_file_name(evil) + ".json"}
    assert all(p.resolve().is_relative_to(report_dir.resolve()) for p in report_dir.rglob("*"))


def test_safe_file_names_are_plain_and_collision_free():
    assert safe_file_name("q001") == "q001"
    names = {safe_file_name(i) for i in ("a/b", "a_b", "a\\b", "..", ".", "../a_b", "a b")}
    assert len(names) == 7
    for name in names:
        assert "/" not in name and "\\" not in name and not name.startswith(".")


def test_failure_reasons_keep_their_brackets(dataset, built_tiny_site, tmp_path):
    """Issue 12, finding 11: rich markup swallowed `[x, y]` of "has no position_xy_m [x, y]"."""
    data = _copy(dataset, tmp_path)
    (data / "q000" / "truth.json").write_text(json.dumps({"position_xy_m": "here"}))
    result = run_cli(
        "eval", data, "--site", built_tiny_site, *ORACLE, "--jobs", "1",
        "--report", tmp_path / "r", "--limit", "1",
    )  # fmt: skip
    assert "has no position_xy_m [x, y] in metres" in " ".join(result.stderr.split())


def _metrics_without_times(report: dict) -> dict:
    return {
        name: {k: v for k, v in metrics.items() if k != "stage_median_s"}
        for name, metrics in report["variants"].items()
    }


def test_eval_on_a_local_dask_cluster_gives_the_local_pool_s_metrics(
    dataset, built_tiny_site, tmp_path
):
    """Issue 18: one code path for the local pool and a Dask cluster's workers (here a
    LocalCluster of 2 worker processes on 127.0.0.1), with identical metrics and rows."""
    from distributed import LocalCluster

    from sweeploc_cli.core.executors import dask_pool
    from sweeploc_cli.errors import InputError

    args = ("eval", dataset, "--site", built_tiny_site, *ORACLE, "--plots", "none",
            "--variant", "hmm:filter=hmm", "--variant", "argmax:filter=argmax")  # fmt: skip
    local = run_cli(*args, "--jobs", "2", "--report", tmp_path / "local")
    assert local.returncode == 0, local.stderr
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:  # fmt: skip
        on_dask = run_cli(
            *args, "--scheduler", cluster.scheduler_address, "--report", tmp_path / "dask"
        )
        # a worker that cannot see a folder stops eval before any query is sent
        with pytest.raises(InputError, match="cannot see .*nowhere.*shared file system"):
            with dask_pool(cluster.scheduler_address, 1, [tmp_path / "nowhere"]):
                pass
    assert on_dask.returncode == 0, on_dask.stderr
    reports = [json.loads((tmp_path / f / "report.json").read_text()) for f in ("local", "dask")]
    assert _metrics_without_times(reports[0]) == _metrics_without_times(reports[1])
    assert reports[1]["failed_queries"] == []
    rows = [sorted((tmp_path / f / "queries").glob("*.json")) for f in ("local", "dask")]
    assert [p.name for p in rows[0]] == [p.name for p in rows[1]]


def test_a_scheduler_that_is_not_there_is_one_clear_line(dataset, built_tiny_site, tmp_path):
    result = run_cli(
        "eval", dataset, "--site", built_tiny_site, *ORACLE, "--scheduler", "tcp://127.0.0.1:9",
        "--report", tmp_path / "r",
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert "cannot reach the scheduler" in one_error_line(result)


def test_make_dataset_renders_the_same_clips_on_a_dask_cluster(built_tiny_site, tmp_path):
    """Issue 18: make-dataset's clips are the same rendered here or on a Dask cluster."""
    from distributed import LocalCluster

    args = ("make-dataset", built_tiny_site, "--queries", "2", "--seed", "4",
            "--size", "160x120", "--duration-s", "1.5")  # fmt: skip
    here = run_cli(*args, "--out", tmp_path / "here")
    assert here.returncode == 0, here.stderr
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:  # fmt: skip
        there = run_cli(*args, "--out", tmp_path / "dask", "--scheduler", cluster.scheduler_address)
    assert there.returncode == 0, there.stderr
    listings = [json.loads((tmp_path / f / "dataset.json").read_text()) for f in ("here", "dask")]
    assert listings[0]["queries"] == listings[1]["queries"]
    for query in listings[0]["queries"]:
        for name in ("video.mp4", "compass.csv"):
            mine = (tmp_path / "here" / query["path"] / name).read_bytes()
            assert mine == (tmp_path / "dask" / query["path"] / name).read_bytes(), name


def test_identification_is_scored_on_the_labels_the_locator_chose():
    from types import SimpleNamespace

    from sweeploc_cli.evaluate.runner import found_sequence

    filter_labels = Artifact(data={"observations": [{"landmark": "a"}, {"landmark": "b"}]})
    robust = SimpleNamespace(
        artifacts={"filter": filter_labels, "locate": Artifact(data={"success": True})}
    )
    assert found_sequence(robust) == ["a", "b"]
    joint = SimpleNamespace(
        artifacts={
            "filter": filter_labels,
            "locate": Artifact(data={"success": True, "key_frame_labels": ["c", None]}),
        }
    )
    assert found_sequence(joint) == ["c", "b"]  # an outlier key frame keeps the filter's label
