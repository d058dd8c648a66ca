"""kernels/ground.py: the lowest-point formula against robot.geom_lowest_z, and lift_to_ground against
C MuJoCo kinematics of the shifted states."""

import mujoco
import numpy as np
import pytest
import warp as wp

from warploco import robot
from warploco.kernels import ground as kg


@pytest.fixture(scope="module")
def model():
    return robot.compile_model(options=robot.SpecOptions(scene=True, self_collisions=False))


@wp.kernel
def _lowest_harness(
    types: wp.array[wp.int32],
    sizes: wp.array[wp.vec3],
    center_z: wp.array[float],
    xmat: wp.array[wp.mat33],
    out: wp.array[float],
):
    i = wp.tid()
    out[i] = kg.geom_lowest_z(types[i], sizes[i], center_z[i], xmat[i])


def _random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    mats = np.empty((n, 9))
    for k in range(n):
        mujoco.mju_quat2Mat(mats[k], q[k])
    return mats.reshape(n, 3, 3)


def test_geom_lowest_z_matches_the_numpy_formula(cpu, rng):
    n = 400
    types = rng.choice(np.asarray(kg.SUPPORTED_GEOMS), size=n).astype(np.int32)
    sizes = rng.uniform(0.01, 0.3, size=(n, 3))
    cz = rng.uniform(-1, 1, size=n)
    mats = _random_rotations(rng, n)
    mats[:8] = np.eye(3)  # axis-aligned cases: |cz| = 1 for the cylinder term
    expected = np.array(
        [robot.geom_lowest_z(types[i : i + 1], sizes[i : i + 1], cz[i : i + 1], mats[i, 2][None])[0] for i in range(n)]
    )
    out = wp.zeros(n, dtype=float, device=cpu)
    wp.launch(
        _lowest_harness,
        dim=n,
        inputs=[
            wp.array(types, dtype=wp.int32, device=cpu),
            wp.array(sizes.astype(np.float32), dtype=wp.vec3, device=cpu),
            wp.array(cz.astype(np.float32), dtype=float, device=cpu),
            wp.array(mats.astype(np.float32), dtype=wp.mat33, device=cpu),
        ],
        outputs=[out],
        device=cpu,
    )
    np.testing.assert_allclose(out.numpy(), expected, atol=2e-6)


FIELDS = ("geom_xpos", "xpos", "xipos", "xanchor", "site_xpos", "subtree_com")


def _kinematics(m, qpos):
    """C MuJoCo positions of each qpos row (mj_kinematics + mj_comPos). Dict of (N, ...) float64."""
    d = mujoco.MjData(m)
    out = {k: [] for k in (*FIELDS, "geom_xmat", "lowest")}
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for k in FIELDS:
            out[k].append(getattr(d, k).copy())
        out["geom_xmat"].append(d.geom_xmat.reshape(-1, 3, 3).copy())
        out["lowest"].append(robot.lowest_geom_point(m, d))
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.parametrize("clearance", [0.0, 0.001, 0.05])
def test_lift_matches_c_mujoco_on_the_shifted_states(cpu, rng, model, random_qpos, clearance):
    n = 48
    qpos = random_qpos(rng, n, spread=0.8)
    qpos[:, 2] = rng.uniform(-0.3, 1.5, size=n)  # buried, floating, and in between
    qpos = qpos.astype(np.float32).astype(np.float64)
    kin = _kinematics(model, qpos)
    mask = rng.random(n) < 0.6
    mask[:2] = True, False
    arr = {k: wp.array(kin[k].astype(np.float32), dtype=wp.vec3, device=cpu) for k in FIELDS}
    xmat = wp.array(kin["geom_xmat"].astype(np.float32), dtype=wp.mat33, device=cpu)
    q = wp.array(qpos.astype(np.float32), dtype=float, device=cpu)
    lift = wp.array(np.full(n, 7.0, np.float32), dtype=float, device=cpu)
    params = kg.ground_params(model, clearance, device=cpu)
    kg.lift_to_ground(params, wp.array(mask, dtype=wp.bool, device=cpu), q, arr["geom_xpos"], xmat, arr["xpos"],
                      arr["xipos"], arr["xanchor"], arr["site_xpos"], arr["subtree_com"], lift)  # fmt: skip
    q_new = q.numpy().astype(np.float64)
    # Untouched envs: bitwise the same, lift_out included.
    np.testing.assert_array_equal(q_new[~mask], qpos[~mask])
    assert np.all(lift.numpy()[~mask] == 7.0)
    for k in FIELDS:
        np.testing.assert_array_equal(arr[k].numpy()[~mask], kin[k][~mask].astype(np.float32))
    # Lifted envs: only the root height moved, by the reported amount, and C MuJoCo on the new
    # qpos puts the lowest point at the clearance and agrees with every shifted position.
    np.testing.assert_array_equal(np.delete(q_new[mask], 2, axis=1), np.delete(qpos[mask], 2, axis=1))
    np.testing.assert_allclose(q_new[mask, 2] - qpos[mask, 2], lift.numpy()[mask], atol=2e-6)
    np.testing.assert_allclose(lift.numpy()[mask], clearance - kin["lowest"][mask], atol=2e-6)
    after = _kinematics(model, q_new[mask])
    np.testing.assert_allclose(after["lowest"], clearance, atol=5e-6)
    for k in FIELDS:
        np.testing.assert_allclose(arr[k].numpy()[mask], after[k], atol=5e-6, err_msg=k)
    np.testing.assert_array_equal(arr["geom_xpos"].numpy()[:, 0], kin["geom_xpos"][:, 0].astype(np.float32))  # floor


def test_bad_input_raises(cpu, model):
    with pytest.raises(ValueError, match="ground_clearance"):
        kg.ground_params(model, -0.01)
    spec = robot.build_spec(robot.H1, robot.SpecOptions(scene=True))
    spec.body("pelvis").add_geom(type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="unsupported mjtGeom"):
        kg.ground_params(spec.compile(), 0.001)
    p = kg.ground_params(model, 0.001, device=cpu)
    n = 3
    v = lambda k: wp.zeros((n, k), dtype=wp.vec3, device=cpu)  # noqa: E731
    ng, nb, nj, ns = model.ngeom, model.nbody, model.njnt, model.nsite
    args = dict(
        mask=wp.zeros(n, dtype=wp.bool, device=cpu),
        qpos=wp.zeros((n, model.nq), dtype=float, device=cpu),
        geom_xpos=v(ng),
        geom_xmat=wp.zeros((n, ng), dtype=wp.mat33, device=cpu),
        xpos=v(nb),
        xipos=v(nb),
        xanchor=v(nj),
        site_xpos=v(ns),
        subtree_com=v(nb),
        lift_out=wp.zeros(n, dtype=float, device=cpu),
    )
    kg.lift_to_ground(p, **args)  # the valid call runs
    with pytest.raises(ValueError, match="mask"):
        kg.lift_to_ground(p, **{**args, "mask": wp.zeros(n + 1, dtype=wp.bool, device=cpu)})
    with pytest.raises(ValueError, match="geom_xmat"):
        kg.lift_to_ground(p, **{**args, "geom_xmat": wp.zeros((n, ng), dtype=wp.vec3, device=cpu)})
    with pytest.raises(ValueError, match="site_ids"):
        kg.lift_to_ground(p, **{**args, "site_xpos": v(ns - 1)})
    with pytest.raises(ValueError, match="GroundParams"):
        kg.lift_to_ground(object(), **args)
