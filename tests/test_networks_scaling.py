import torch

from guide.envs.observations import CRITIC_VEC_DIM, CRITIC_VEC_SLICES
from guide.networks.scaling import CRITIC_DIM, CRITIC_TAIL, InputScaling
from guide.robot.backend import PROPRIO_SLICES
from guide.robot.kinematics import default_joint_pos


def test_critic_layout_matches_the_env():
    assert CRITIC_DIM == CRITIC_VEC_DIM
    i = 46
    for name, n, _ in CRITIC_TAIL:
        assert CRITIC_VEC_SLICES[name] == (i, i + n), name
        i += n


def test_frames_and_poses_come_out_order_one():
    sc = InputScaling(46, 66)
    frame = torch.zeros(46)
    frame[PROPRIO_SLICES["t_ep"]] = 60.0
    frame[PROPRIO_SLICES["q"]] = default_joint_pos()
    frame[PROPRIO_SLICES["q_target_prev"]] = default_joint_pos()
    frame[PROPRIO_SLICES["dq"]] = 20.0
    out = sc.frames(frame)
    assert torch.allclose(out[PROPRIO_SLICES["t_ep"]], torch.tensor([6.0]))
    assert torch.all(out[PROPRIO_SLICES["q"]] == 0) and torch.all(
        out[PROPRIO_SLICES["q_target_prev"]] == 0
    )
    assert torch.allclose(out[PROPRIO_SLICES["dq"]], torch.full((12,), 2.0))
    assert torch.allclose(sc.pose(torch.tensor([10.0, -5.0, 3.0])), torch.tensor([2.0, -1.0, 3.0]))
    vec = torch.zeros(66)
    vec[:46] = frame
    vec[50:53] = torch.tensor([10.0, 5.0, 1.0])
    c = sc.critic(vec)
    assert torch.allclose(c[:46], out) and torch.allclose(c[50:53], torch.tensor([2.0, 1.0, 1.0]))


def test_disabled_is_identity_and_not_in_state_dict():
    sc = InputScaling(46, 66, enabled=False)
    x = torch.randn(5, 46)
    assert torch.equal(sc.frames(x), x)
    assert not sc.state_dict()  # derived constants, not checkpointed
