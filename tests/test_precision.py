"""The precision policy (omm_magnets.precision): defaults per platform and scene, and clear refusals."""
import pytest

from omm_magnets.errors import InputError
from omm_magnets.precision import (OPEN_SCENE, PRECISIONS, SCENE_PRECISION, check_precision, default_precision,
                                   scene_precision)

CONTACT_SCENES = ["ring", "column", "column-growth"]


@pytest.mark.parametrize("platform", ["CPU", "Reference"])
@pytest.mark.parametrize("scene", [None, "ring", "column", "spheres"])
def test_cpu_and_reference_take_no_precision(platform, scene):
    assert default_precision(platform, scene) is None
    assert check_precision(platform, None, scene) is None


@pytest.mark.parametrize("platform", ["OpenCL", "CUDA"])
@pytest.mark.parametrize("scene", CONTACT_SCENES)
def test_contact_scenes_default_to_mixed_and_refuse_single(platform, scene):
    assert default_precision(platform, scene) == "mixed"
    assert check_precision(platform, None, scene) == "mixed"
    for precision in ("mixed", "double"):
        assert check_precision(platform, precision, scene) == precision
    with pytest.raises(InputError, match="precision") as error:
        check_precision(platform, "single", scene)
    message = str(error.value)
    assert "mixed" in message and "double" in message and scene in message   # the allowed values and the scene


@pytest.mark.parametrize("scene", [None, "spheres", "custom", "something-new"])
def test_scenes_without_a_stated_accuracy_accept_every_precision(scene):
    assert scene_precision(scene) is OPEN_SCENE
    assert default_precision("OpenCL", scene) == "mixed"
    for precision in PRECISIONS:
        assert check_precision("CUDA", precision, scene) == precision


def test_a_scene_with_a_stated_accuracy_defaults_to_its_cheapest_allowed_precision():
    order = list(PRECISIONS)                      # single < mixed < double in cost on a GPU
    for rule in SCENE_PRECISION.values():
        assert rule.default in rule.allowed
        assert all(order.index(rule.default) <= order.index(p) for p in rule.allowed)
        assert rule.accuracy and rule.evidence    # every rule says what it protects and why
    assert OPEN_SCENE.default == "mixed" and OPEN_SCENE.evidence


def test_a_rule_must_be_consistent():
    from omm_magnets.precision import ScenePrecision
    with pytest.raises(ValueError, match="allowed"):
        ScenePrecision("x", ("half",), "y")
    with pytest.raises(ValueError, match="preferred"):
        ScenePrecision("x", ("double",), "y", preferred="mixed")


@pytest.mark.parametrize("platform", ["OpenCL", "CPU", "Reference"])
def test_a_value_that_is_no_precision_names_the_allowed_values(platform):
    with pytest.raises(InputError, match="precision must be one of single, mixed, double"):
        check_precision(platform, "quad", "ring")


@pytest.mark.parametrize("precision", ["single", "mixed"])
def test_reference_is_double_only(precision):
    with pytest.raises(InputError, match="precision must be double"):
        check_precision("Reference", precision)
    assert check_precision("Reference", "double") == "double"


def test_a_magnet_system_is_read_by_its_scene_name():
    class Built:                                  # what check_precision reads of a MagnetSystem
        parameters = {"scene": "ring"}
    assert default_precision("OpenCL", Built()) == "mixed"
    with pytest.raises(InputError, match="precision"):
        check_precision("OpenCL", "single", Built())
    with pytest.raises(InputError, match="scene"):
        default_precision("OpenCL", 12)


def test_a_real_ring_system_is_recognised():
    from omm_magnets.engine import EngineOptions, build_system
    from omm_magnets.systems.ring import RingScene
    scene = RingScene(6, amplitude=0.05)
    msys = build_system(scene.assembly(), scene.terms(), EngineOptions(dipole_engine="custom", integrator="custom"),
                        scene="ring")
    assert msys.parameters["scene"] == "ring"
    with pytest.raises(InputError, match="precision"):
        check_precision("CUDA", "single", msys)
    if isinstance(getattr(scene, "name", None), str):      # a scene object names itself
        assert scene_precision(scene) is SCENE_PRECISION["ring"]
