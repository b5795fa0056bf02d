"""Robot loading and forward kinematics: pytorch-kinematics as the oracle, load errors."""

import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import shared_path
from jaxtrack.robot import (
    URDFError,
    URDFWarning,
    builtin_path,
    builtin_robots,
    forward_kinematics,
    joint_vector,
    load_robot,
)
from jaxtrack.robot.urdf import _captured_parser_messages

DATA = Path(__file__).parent / "data" / "urdf"
BRANCHED = DATA / "branched_tree.urdf"
REAL = ("robots", "igus_robolink_rl_dp_5", "igus_robolink_rl_dp_5.urdf")
FK_POS_TOL = 1e-5  # m, float32
FK_ROT_TOL = 1e-5  # rad
N_CONFIGS = 128


def _pk_chain(path):
    import pytorch_kinematics as pk

    with _captured_parser_messages([]):
        return pk.build_chain_from_urdf(Path(path).read_text().encode())


def _random_q(robot, n, seed=0):
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    return np.random.default_rng(seed).uniform(lo, hi, (n, robot.num_joints)).astype(np.float32)


def _rot_angle(Ra, Rb):
    """Angle of Ra^T Rb, from ||Ra - Rb||_F = 2 sqrt(2) sin(angle / 2) (well conditioned
    near 0, unlike arccos of the trace)."""
    f = np.linalg.norm(Ra - Rb, axis=(-2, -1))
    return 2 * np.arcsin(np.clip(f / (2 * np.sqrt(2)), 0, 1))


def _check_fk_against_pk(path, robot):
    import torch

    chain = _pk_chain(path)
    assert tuple(chain.get_joint_parameter_names()) == robot.joint_names
    q = _random_q(robot, N_CONFIGS)
    ours = np.asarray(jax.jit(jax.vmap(forward_kinematics, (None, 0)))(robot, jnp.asarray(q)))
    ref = chain.forward_kinematics(torch.as_tensor(q))
    for li, name in enumerate(robot.link_names):
        M = ref[name].get_matrix().numpy()
        pos_err = np.abs(ours[:, li, :3, 3] - M[:, :3, 3]).max()
        rot_err = _rot_angle(ours[:, li, :3, :3].astype(np.float64), M[:, :3, :3].astype(np.float64)).max()
        assert pos_err <= FK_POS_TOL, (name, pos_err)
        assert rot_err <= FK_ROT_TOL, (name, rot_err)
    return q, ours


def test_fk_builtin_matches_pytorch_kinematics():
    robot = load_robot("robolink_rl_dp5")
    _check_fk_against_pk(builtin_path("robolink_rl_dp5"), robot)


def test_fk_real_urdf_matches_pytorch_kinematics():
    path = shared_path(*REAL)
    robot = load_robot(path)
    _check_fk_against_pk(path, robot)


def test_builtin_has_the_real_kinematics():
    """Same joint names, origins, axes and limits as the manufacturer's URDF."""
    real = load_robot(shared_path(*REAL))
    ours = load_robot("robolink_rl_dp5")
    assert ours.joint_names == real.joint_names
    assert ours.link_names == real.link_names
    assert ours.link_joint == real.link_joint
    np.testing.assert_array_equal(ours.lower, real.lower)
    np.testing.assert_array_equal(ours.upper, real.upper)
    np.testing.assert_allclose(ours.origin, real.origin, atol=1e-7)
    np.testing.assert_allclose(ours.axis[1:6], real.axis[1:6], atol=0)
    q = _random_q(ours, 16, seed=3)
    fk = jax.vmap(forward_kinematics, (None, 0))
    np.testing.assert_allclose(fk(ours, q), fk(real, q), atol=1e-6)


def test_fk_branched_tree_matches_pytorch_kinematics():
    with pytest.warns(URDFWarning):
        robot = load_robot(BRANCHED)
    assert robot.parent == (-1, 0, 1, 2, 1, 4, 1, 6)
    assert np.isinf(robot.lower[robot.joint_names.index("left_elbow")])  # continuous
    _check_fk_against_pk(BRANCHED, robot)


def test_fk_jit_vmap_equal_eager():
    robot = load_robot("robolink_rl_dp5")
    q = _random_q(robot, 6, seed=1)
    eager = np.stack([np.asarray(forward_kinematics(robot, qi)) for qi in q])
    np.testing.assert_allclose(jax.jit(forward_kinematics)(robot, q[2]), eager[2], atol=1e-6)
    np.testing.assert_allclose(jax.vmap(forward_kinematics, (None, 0))(robot, q), eager, atol=1e-6)
    # the flange at the zero pose: (0.46, 0, 0.505) m (shared/README.md)
    T0 = forward_kinematics(robot, np.zeros(5, np.float32))
    np.testing.assert_allclose(T0[robot.link_index("flange"), :3, 3], [0.46, 0.0, 0.505], atol=5e-4)


def test_fk_wrong_q_shape():
    robot = load_robot("robolink_rl_dp5")
    with pytest.raises(ValueError, match="joint1"):
        forward_kinematics(robot, np.zeros(4, np.float32))


def test_mimic_joint_follows_its_leader(tmp_path):
    text = BRANCHED.read_text().replace(
        '<joint name="right_shoulder" type="revolute">',
        '<joint name="right_shoulder" type="revolute">\n    <mimic joint="left_shoulder" multiplier="-0.5" offset="0.1"/>')
    p = tmp_path / "mimic.urdf"
    p.write_text(text)
    with pytest.warns(URDFWarning):
        mimic = load_robot(p)
        free = load_robot(BRANCHED)
    assert "right_shoulder" not in mimic.joint_names
    q = _random_q(mimic, 8, seed=2)
    qf = np.zeros((8, free.num_joints), np.float32)
    for i, n in enumerate(free.joint_names):
        if n == "right_shoulder":
            qf[:, i] = -0.5 * q[:, mimic.joint_names.index("left_shoulder")] + 0.1
        else:
            qf[:, i] = q[:, mimic.joint_names.index(n)]
    fk = jax.vmap(forward_kinematics, (None, 0))
    np.testing.assert_allclose(fk(mimic, q), fk(free, qf), atol=1e-6)


def test_joint_vector():
    robot = load_robot("robolink_rl_dp5")
    names = ["joint5", "joint3", "joint1", "joint2", "joint4", "gripper"]
    vals = [5.0, 3.0, 1.0, 2.0, 4.0, 9.0]
    np.testing.assert_array_equal(joint_vector(robot, names, vals), [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(joint_vector(robot, dict(zip(names, vals))), [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(joint_vector(robot, (names, vals)), [1, 2, 3, 4, 5])
    with pytest.raises(KeyError, match=r"\['joint2', 'joint4'\]"):
        joint_vector(robot, {"joint1": 0.0, "joint3": 0.0, "joint5": 0.0})


def test_builtin_loads_from_package_data():
    assert "robolink_rl_dp5" in builtin_robots()
    p = builtin_path("robolink_rl_dp5")
    assert p.is_file() and "jaxtrack" in p.parts and "data" in p.parts
    robot = load_robot("robolink_rl_dp5")
    assert robot.base_link == "base_link" and robot.num_joints == 5
    assert robot.geometry.num_solids > 0 and not robot.geometry.needs_culling


# ------------------------------------------------------------------------------------
# Load-time errors and warnings
# ------------------------------------------------------------------------------------

MINI = """<?xml version="1.0"?>
<robot name="mini">
  <link name="a"><collision><geometry>{geom}</geometry></collision></link>
  <link name="b"/>
  <joint name="j_ab" type="{jtype}">
    <parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def _write(tmp_path, name="mini.urdf", geom='<box size="1 1 1"/>', jtype="revolute", text=None):
    p = tmp_path / name
    p.write_text(text if text is not None else MINI.format(geom=geom, jtype=jtype))
    return p


@pytest.mark.parametrize("jtype", ["floating", "planar"])
def test_unsupported_joint_names_file_and_joint(tmp_path, jtype):
    p = _write(tmp_path, jtype=jtype)
    with pytest.raises(URDFError) as e:
        load_robot(p)
    assert str(p) in str(e.value) and "'j_ab'" in str(e.value) and jtype in str(e.value)


def test_missing_mesh_names_file_link_and_mesh(tmp_path):
    p = _write(tmp_path, geom='<mesh filename="meshes/nothere.stl"/>')
    with pytest.raises(URDFError) as e:
        load_robot(p)
    msg = str(e.value)
    assert str(p) in msg and "link 'a'" in msg and "nothere.stl" in msg


def test_unresolved_package_uri_names_package(tmp_path):
    p = _write(tmp_path, geom='<mesh filename="package://no_such_pkg/meshes/x.stl"/>')
    with pytest.raises(URDFError) as e:
        load_robot(p)
    assert str(p) in str(e.value) and "no_such_pkg" in str(e.value) and "link 'a'" in str(e.value)


def test_malformed_xml_names_file(tmp_path):
    p = _write(tmp_path, text="<robot name='x'><link name='a'></robot>")
    with pytest.raises(URDFError) as e:
        load_robot(p)
    assert str(p) in str(e.value) and "malformed" in str(e.value)


def test_unknown_joint_child_names_joint(tmp_path):
    p = _write(tmp_path, text=MINI.format(geom='<box size="1 1 1"/>', jtype="fixed").replace(
        '<child link="b"/>', '<child link="zz"/>'))
    with pytest.raises(URDFError) as e:
        load_robot(p)
    assert str(p) in str(e.value) and "'j_ab'" in str(e.value) and "'zz'" in str(e.value)


def test_visual_fallback_warns_naming_link(tmp_path):
    with pytest.warns(URDFWarning, match="right_slider.*visual") as rec:
        robot = load_robot(BRANCHED)
    assert any(str(BRANCHED) in str(w.message) for w in rec)
    assert robot.link_index("right_slider") in robot.geometry.sphere_link


def test_parser_messages_summarised_once(capfd):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        load_robot(BRANCHED)
    out, err = capfd.readouterr()
    assert "Unknown attribute" not in out + err
    summary = [w for w in rec if "ignored" in str(w.message)]
    assert len(summary) == 1
    msg = str(summary[0].message)
    assert "12 unsupported" in msg and "verbose=True" in msg and msg.count("Unknown attribute") == 3
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        load_robot(BRANCHED, verbose=True)
    msg = [str(w.message) for w in rec if "ignored" in str(w.message)][0]
    assert msg.count("Unknown attribute") == 12 and "mu_viscous" in msg


def test_package_uri_resolution(tmp_path):
    """package:// URIs resolve through package_map and through the URDF's parent folders."""
    import trimesh

    pkg = tmp_path / "my_robot_description"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    trimesh.creation.box((0.2, 0.1, 0.1)).export(pkg / "meshes" / "box.stl")
    p = _write(pkg / "urdf", geom='<mesh filename="package://my_robot_description/meshes/box.stl"/>')
    r1 = load_robot(p)
    r2 = load_robot(p, package_map={"my_robot_description": str(pkg)})
    assert len(r1.geometry.hull_link) == len(r2.geometry.hull_link) == 1
    np.testing.assert_allclose(np.sort(r1.geometry.hull_offset[0][:6]), [0.05] * 4 + [0.1] * 2, atol=1e-6)
