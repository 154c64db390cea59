"""The stage contract: registration checks, misspelt hooks, the artifact contract after every
run, preference-driven defaults, and settings declared once."""

from importlib.metadata import EntryPoint

import numpy as np
import pytest
from helpers import run_cli
from stage_plugins import broken_artifacts, preferred

from sweeploc_cli.core import Artifact, Setting, Stage
from sweeploc_cli.core import registry as registry_module
from sweeploc_cli.core.contract import check_artifact
from sweeploc_cli.core.registry import StageRegistry, new_plugin_manager, stage_registry
from sweeploc_cli.core.selection import checked_setting, default_stage, resolve_selection
from sweeploc_cli.errors import InputError, PluginError, StageContractError


def test_a_misspelt_hook_is_an_error_naming_the_plugin(monkeypatch):
    fake = EntryPoint("misspelt", "stage_plugins.misspelt_hook", registry_module.GROUP)
    monkeypatch.setattr(registry_module, "entry_points", lambda group: [fake])
    with pytest.raises(PluginError, match="plugin misspelt:.*sweeploc_register_stage"):
        new_plugin_manager()


def test_a_plugin_that_fails_to_import_costs_a_warning_not_the_tool(monkeypatch, caplog):
    fake = EntryPoint("gone", "stage_plugins.does_not_exist", registry_module.GROUP)
    monkeypatch.setattr(registry_module, "entry_points", lambda group: [fake])
    pm = new_plugin_manager()
    assert pm.get_plugin("gone") is None
    assert "skipping plugin gone" in caplog.text


@pytest.mark.parametrize(
    "attrs, message",
    [
        ({"kind": "detekt", "name": "x"}, "kind must be one of"),
        ({"kind": "detect", "name": ""}, "has no name"),
        ({"kind": "detect", "name": "x", "version": "2"}, "version must be a whole number"),
        ({"kind": "detect", "name": "x", "uses": ("video", "gps")}, "uses gps"),
    ],
)
def test_registration_checks_the_declared_contract(attrs, message):
    stage = type("Bad", (Stage,), attrs)
    with pytest.raises(PluginError, match=message):
        StageRegistry().register(stage)


def test_only_stage_subclasses_register():
    with pytest.raises(PluginError, match="must subclass"):
        StageRegistry().register(type("Loose", (), {"kind": "detect", "name": "x"}))


def test_a_wrong_artifact_fails_with_the_stage_and_the_key():
    locator = broken_artifacts.NoSuccessLocator()
    with pytest.raises(StageContractError, match=r"locate=test-no-success .*'success'"):
        check_artifact(locator, locator.run(None, {}))
    not_artifact = broken_artifacts.NotAnArtifact()
    with pytest.raises(StageContractError, match="returned dict, not an Artifact"):
        check_artifact(not_artifact, not_artifact.run(None, {}))


def test_array_shapes_are_checked_against_the_landmark_count():
    detect = Artifact({"landmarks": ["a", "b"]})
    tracker = broken_artifacts.WrongShapeTracker()
    with pytest.raises(
        StageContractError, match=r"'probs' has 2 along axis 1 \(K\+1\), expected 3"
    ):
        check_artifact(tracker, tracker.run(None, {"detect": detect}))


def test_rows_must_agree_across_arrays():
    stage = broken_artifacts.WrongShapeTracker()
    arrays = {
        "sequence": np.zeros(3, np.int32),
        "frame_index": np.zeros(2, np.int32),
        "box_xywh": np.zeros((3, 4)),
        "score": np.zeros(3),
        "probs": np.zeros((3, 2)),
    }
    with pytest.raises(StageContractError, match="'frame_index' has 2 along axis 0 \\(R\\)"):
        check_artifact(stage, Artifact({"landmarks": ["a"]}, arrays))


def test_identify_needs_one_eta_row_per_observation():
    stage = type("Identify", (Stage,), {"kind": "identify", "name": "x"})()
    data = {"landmarks": ["a", "b"], "observations": [{}, {}], "direction": "cw"}
    check_artifact(stage, Artifact(data, {"eta": np.full((2, 2), 0.5)}))
    with pytest.raises(StageContractError, match="'eta' has 1 along axis 0 \\(N\\), expected 2"):
        check_artifact(stage, Artifact(data, {"eta": np.full((1, 2), 0.5)}))


def test_the_pipeline_checks_every_artifact(built_tiny_site, tmp_path):
    from sweeploc_cli.api import open_site

    pm = registry_module.plugin_manager()
    pm.register(broken_artifacts, name="broken")
    try:
        site = open_site(built_tiny_site, stage_registry())
        identify = Artifact(
            {"landmarks": site.landmark_ids, "observations": [], "direction": "cw"},
            {"eta": np.zeros((0, len(site.landmark_ids)))},
        )
        with pytest.raises(StageContractError, match="filter=test-dict"):
            site.triangulate(identify, stages={"filter": "test-dict"})
    finally:
        pm.unregister(broken_artifacts)


def test_the_declared_preference_decides_the_default():
    registry = stage_registry()
    assert default_stage(registry, "filter") == "hmm"
    registry.register(preferred.PreferredFilter)
    registry.register(preferred.NeverDefaultFilter)
    assert default_stage(registry, "filter") == "test-preferred"
    assert resolve_selection(registry).names["filter"] == "test-preferred"
    # without the preferred one, the negative preference still never wins (alphabetically first)
    del registry.stages["filter"]["test-preferred"]
    assert default_stage(registry, "filter") == "hmm"


def test_a_built_detector_family_beats_preference():
    registry = stage_registry()

    class Build:
        detectors = {"sift": object()}

    assert default_stage(registry, "detect") == "cnn"
    assert default_stage(registry, "detect", Build()) == "sift"


def test_settings_are_declared_once_and_derived():
    class Example(Stage):
        kind, name = "locate", "example"
        settings = (
            Setting("sigma_deg", 4.0, "bearing noise", range=">0"),
            Setting("mode", "fast", "how hard to try"),
        )

    assert Example.default_conf == {"sigma_deg": 4.0, "mode": "fast"}
    assert Example.conf_ranges == {"sigma_deg": ">0"}
    assert Example({"mode": "slow"}).conf == {"sigma_deg": 4.0, "mode": "slow"}
    assert checked_setting(Example, "sigma_deg", 2) == 2.0
    with pytest.raises(InputError, match="must be >0"):
        checked_setting(Example, "sigma_deg", 0)
    with pytest.raises(InputError, match="has no such setting"):
        checked_setting(Example, "sigma", 1)


def test_a_text_setting_with_choices_refuses_any_other_before_running():
    class Example(Stage):
        kind, name = "locate", "example"
        settings = (Setting("mode", "fast", "how hard to try", range="fast|slow"),)

    assert checked_setting(Example, "mode", "slow") == "slow"
    with pytest.raises(InputError, match="must be one of 'fast', 'slow', got 'zzz'"):
        checked_setting(Example, "mode", "zzz")
    with pytest.raises(ValueError, match="default 'fast' not in slow"):
        Setting("mode", "fast", range="slow")


def test_a_setting_declared_twice_or_with_a_bad_range_fails_at_import():
    with pytest.raises(TypeError, match="declares a setting twice"):
        type("Twice", (Stage,), {"settings": (Setting("a", 1), Setting("a", 2))})
    with pytest.raises(ValueError, match="bad setting range"):
        Setting("a", 1, range="positive")


def test_stages_json_carries_each_setting_with_help_and_range():
    import json

    result = run_cli("stages", "--json")
    assert result.returncode == 0, result.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(result.stdout)["stages"]}
    kcf = rows[("track", "kcf")]
    scale = next(s for s in kcf["settings"] if s["name"] == "scale")
    assert scale["range"] == "0.05..1" and scale["default"] == 0.5 and scale["help"]
    assert rows[("detect", "cnn")]["family"] == "cnn"
    assert rows[("detect", "oracle")]["preference"] < 0
    assert all(s["name"] in r["conf"] for r in rows.values() for s in r["settings"])
