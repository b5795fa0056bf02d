import jax
import numpy as np
import pytest

from jaxtrack import Config, Params
from jaxtrack.config import ConfigError, dump_config, load_config, parse_config


def test_paper_yaml_holds_the_papers_values():
    s = load_config("paper")
    p = s.params
    assert s.config.assignment == "paper"
    assert float(p.get("d_th1")) == pytest.approx(0.075)
    assert float(p.get("d_th2")) == pytest.approx(0.2)
    assert float(p.get("f_V")) == pytest.approx(0.2) and float(p.get("f_n")) == pytest.approx(0.2)
    np.testing.assert_allclose(p.get("q_diag"), [0.1, 0.1, 0.1, 10, 10, 10])
    np.testing.assert_allclose(p.get("r_diag"), [1, 1, 1])
    assert float(p.get("dt_nominal")) == pytest.approx(1 / 45, rel=1e-6)
    assert s.robot == "robolink_rl_dp5"


#: where configs/default.yaml departs from the code's defaults (``Config()``, ``Params()``):
#: its motion model, whose code default stays the paper's constant-velocity filter (a
#: ``Config()`` pairs with ``TrackerState.init``'s 6-long state), and the IMM's quiet share,
#: whose code default 1 is the IMM of the literature (both models alike, what the filterpy
#: oracle of test_imm checks)
DEFAULT_DEPARTS = {"motion": "imm", "imm_quiet": 1e-3}


def test_default_yaml_matches_code_defaults():
    s = load_config("default")
    assert s.config == Config().replace(motion=DEFAULT_DEPARTS["motion"])
    for name in Params.field_names():
        want = DEFAULT_DEPARTS.get(name, Params().get(name))
        np.testing.assert_allclose(np.asarray(s.params.get(name)), np.asarray(want), rtol=1e-6, err_msg=name)


@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"params": {"d_th9": 1}}, "d_th9"),
        ({"config": {"max_trackz": 3}}, "max_trackz"),
        ({"params": {"d_th1": "far"}}, "params.d_th1"),
        ({"params": {"q_diag": [1, 2]}}, "params.q_diag"),
        ({"config": {"max_tracks": 2.5}}, "config.max_tracks"),
        ({"config": {"assignment": "hungarian"}}, "assignment"),
        ({"params": {"q_acc": [1, 2]}}, "params.q_acc"),
        ({"params": {"d_th1": -1}}, "params.d_th1"),
        ({"params": {"min_hits": 1.5}}, "params.min_hits"),
        ({"params": {"flying_angle": 95.0}}, "params.flying_angle"),
        ({"params": {"flying_angle": 0.0}}, "params.flying_angle"),
        ({"params": {"q_acc": [0.1, -0.1, 0.1]}}, "params.q_acc"),
        ({"params": {"imm_switch": -1.0}}, "params.imm_switch"),
        ({"config": {"motion": "singer"}}, "config.motion"),
        ({"bogus": 1}, "bogus"),
        ({"params": {"crop_min": [0, 0, 3]}}, "crop_min"),
    ],
)
def test_bad_config_names_the_key(doc, needle):
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        parse_config(doc)


def test_motion_ca_loads_with_its_noise_and_roundtrips(tmp_path):
    s = parse_config({"base": "default", "config": {"motion": "ca"}, "params": {"q_acc": [0.2, 0.3, 0.4], "p0_acc": 2.0}})
    assert s.config.motion == "ca" and load_config("default").config.motion == "imm"
    np.testing.assert_allclose(s.params.get("q_acc"), [0.2, 0.3, 0.4])
    dump_config(s, tmp_path / "ca.yaml")
    back = load_config(tmp_path / "ca.yaml")
    assert back.config == s.config and float(back.params.get("p0_acc")) == 2.0


def test_manoeuvring_config_is_the_default_with_both_imm_models_alike(tmp_path):
    """configs/manoeuvring.yaml: the shipped default (``motion: imm``) with ``imm_quiet`` 1
    (both models share q_diag); it round-trips through dump_config."""
    s, d = load_config("manoeuvring"), load_config("default")
    assert s.config == d.config and d.config.motion == "imm"
    assert float(s.params.get("imm_quiet")) == 1.0 and float(d.params.get("imm_quiet")) == pytest.approx(1e-3)
    assert float(s.params.get("imm_switch")) == 1.0 and float(s.params.get("p0_acc")) == 4.0
    np.testing.assert_allclose(s.params.get("r_diag"), d.params.get("r_diag"))
    dump_config(s, tmp_path / "imm.yaml")
    back = load_config(tmp_path / "imm.yaml")
    assert back.config == s.config and float(back.params.get("imm_quiet")) == 1.0


def test_roundtrip_and_params_are_a_vmappable_pytree(tmp_path):
    s = load_config("paper")
    path = tmp_path / "x.yaml"
    dump_config(s, path)
    s2 = load_config(path)
    assert s2.config == s.config
    leaves1, leaves2 = jax.tree_util.tree_leaves(s.params), jax.tree_util.tree_leaves(s2.params)
    for a, b in zip(leaves1, leaves2):
        np.testing.assert_allclose(a, b)
    batched = jax.tree_util.tree_map(lambda x: np.stack([x] * 3), s.params)
    out = jax.vmap(lambda p: p.get("d_th1") * 2)(batched)
    assert out.shape == (3,)


def test_base_inheritance(tmp_path):
    path = tmp_path / "child.yaml"
    path.write_text("base: paper\nparams:\n  d_th1: 0.1\n")
    s = load_config(path)
    assert s.config.assignment == "paper"
    assert float(s.params.get("d_th1")) == pytest.approx(0.1)
    assert float(s.params.get("d_th2")) == pytest.approx(0.2)
