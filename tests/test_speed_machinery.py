"""The fast forms both scripts run by default compute what their textbook forms compute: the
fused twin networks against the plain ones (--no-fused-critic) with the same weights (values,
gradients, whole agent updates, the curriculum's value pass), the bf16 wrapper against autocast
itself, and --no-fused-critic training end to end."""

import copy
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.nn as nn
from helpers import read_scalars

import ibc_c_learning
import ibc_sac_continuous

SAC = SimpleNamespace(
    module=ibc_sac_continuous,
    plain=ibc_sac_continuous.Critic,
    fused=ibc_sac_continuous.FusedCritic,
    many=ibc_sac_continuous.q_values_for_many_actions,
    agent=ibc_sac_continuous.SACAgent,
    sizes=(6, 2, 8, 16, 2),
    heads=("q1", "q2"),
    layers="heads",
)
C_LEARNING = SimpleNamespace(
    module=ibc_c_learning,
    plain=ibc_c_learning.Classifier,
    fused=ibc_c_learning.FusedClassifier,
    many=ibc_c_learning.logits_for_many_actions,
    agent=ibc_c_learning.CLearningAgent,
    sizes=(7, 3, 16, 2),
    heads=("c1", "c2"),
    layers="layers",
)
SCRIPTS = pytest.mark.parametrize("s", [SAC, C_LEARNING], ids=["sac", "c_learning"])
BF16 = dict(rtol=3e-2, atol=3e-2)  # bf16 keeps 8 bits of mantissa


def linears(seq):
    return [m for m in seq if isinstance(m, nn.Linear)]


def randomize_vectors(net):
    """Random biases and LayerNorm scales/shifts (the inits set them to 0 and 1), so that every
    parameter shows in the outputs and a mix-up of biases or heads cannot pass unseen."""
    with torch.no_grad():
        for p in net.parameters():
            if p.dim() == 1:
                p.normal_()
    return net


def copy_into(fused, plain, s):
    """Give ``fused`` the plain net's weights: member e of every ensemble layer is head s.heads[e]."""
    with torch.no_grad():
        if hasattr(plain, "trunk"):
            fused.trunk.load_state_dict(plain.trunk.state_dict())
        for layer, *members in zip(getattr(fused, s.layers), *(linears(getattr(plain, h)) for h in s.heads)):
            for e, linear in enumerate(members):
                layer.weight[e].copy_(linear.weight.T)
                layer.bias[e, 0].copy_(linear.bias)
    return fused


def inputs(s, batch=5):
    in_dim, act_dim = s.sizes[0], s.sizes[1]
    return torch.randn(batch, in_dim), torch.rand(batch, act_dim) * 2 - 1


@SCRIPTS
def test_fused_form_with_the_plain_weights_gives_the_same_values_and_gradients(s):
    torch.manual_seed(0)
    plain = randomize_vectors(s.plain(*s.sizes))
    fused = copy_into(s.fused(*s.sizes), plain, s)
    x, a = inputs(s)
    q_plain, q_fused = plain(x, a), fused(x, a)
    assert q_plain.shape == q_fused.shape == (2, 5)
    torch.testing.assert_close(q_fused, q_plain)
    assert not torch.allclose(q_fused, q_plain.flip(0)), "the two heads differ, so a swap would show"
    weights = torch.randn(2, 5)
    (q_plain * weights).sum().backward()
    (q_fused * weights).sum().backward()
    if hasattr(plain, "trunk"):
        for p, f in zip(plain.trunk.parameters(), fused.trunk.parameters()):
            torch.testing.assert_close(f.grad, p.grad)
    for layer, *members in zip(getattr(fused, s.layers), *(linears(getattr(plain, h)) for h in s.heads)):
        for e, linear in enumerate(members):
            torch.testing.assert_close(layer.weight.grad[e], linear.weight.grad.T)
            torch.testing.assert_close(layer.bias.grad[e, 0], linear.bias.grad)


@SCRIPTS
def test_the_fused_form_keeps_its_checkpoint_layout(s):
    """Checkpoints of runs with the fused default load into the fused form: same keys and shapes."""
    net = s.fused(*s.sizes)
    depth = s.sizes[-1]
    keys = [f"{s.layers}.{i}.{p}" for i in range(depth + 1) for p in ("weight", "bias")]
    if hasattr(net, "trunk"):
        keys = [f"trunk.{i}.{p}" for i in (0, 1) for p in ("weight", "bias")] + keys
    assert list(net.state_dict()) == keys
    assert all(net.state_dict()[f"{s.layers}.{i}.weight"].shape[0] == 2 for i in range(depth + 1))


@SCRIPTS
def test_the_flag_picks_the_form(s):
    for fused, cls in ((True, s.fused), (False, s.plain)):
        args = s.module.Args(critic_hidden_dim=16, actor_hidden_dim=16, fused_critic=fused)
        agent = s.agent(10, 2, args, torch.device("cpu"))
        assert type(agent.critic) is cls and type(agent.critic_target) is cls
    assert s.module.Args().fused_critic, "the fused form is the default"


def small_batch(s, rng, in_dim=10, act_dim=2, batch=8):
    b = {
        "x": rng.normal(size=(batch, in_dim)),
        "x_next": rng.normal(size=(batch, in_dim)),
        "action": rng.uniform(-1, 1, (batch, act_dim)),
    }
    if s is SAC:
        return b | {"reward": -rng.integers(0, 2, batch).astype(np.float32)}
    return b | {"n_next": batch // 2}


def twin_agents(s, **flags):
    """A plain-form agent and a fused-form one with the same weights."""
    make = {
        fused: s.module.Args(critic_hidden_dim=16, actor_hidden_dim=16, batch_size=8, fused_critic=fused, **flags)
        for fused in (False, True)
    }
    torch.manual_seed(0)
    plain = s.agent(10, 2, make[False], torch.device("cpu"))
    for net in (plain.critic, plain.critic_target):
        randomize_vectors(net)
    fused = s.agent(10, 2, make[True], torch.device("cpu"))
    fused.actor.load_state_dict(plain.actor.state_dict())
    copy_into(fused.critic, plain.critic, s)
    copy_into(fused.critic_target, plain.critic_target, s)
    return plain, fused


@SCRIPTS
def test_agent_updates_are_the_same_with_either_form(s):
    plain, fused = twin_agents(s)
    rng = np.random.default_rng(0)
    for step in range(3):
        batch = small_batch(s, rng)
        out = {}
        for name, agent in (("plain", plain), ("fused", fused)):
            torch.manual_seed(step)  # the same sampled actions
            out[name] = agent.update(batch, step)
        assert set(out["plain"]) == set(out["fused"])
        for k in out["plain"]:
            torch.testing.assert_close(
                torch.as_tensor(out["fused"][k]), torch.as_tensor(out["plain"][k]), rtol=1e-4, atol=1e-5
            )
        # the gradients the last update left (critic loss, then actor loss) are the same gradients
        for layer, *members in zip(
            getattr(fused.critic, s.layers), *(linears(getattr(plain.critic, h)) for h in s.heads)
        ):
            for e, linear in enumerate(members):
                torch.testing.assert_close(layer.weight.grad[e], linear.weight.grad.T, rtol=1e-4, atol=1e-6)
        for p, f in zip(plain.actor.parameters(), fused.actor.parameters()):
            torch.testing.assert_close(f.grad, p.grad, rtol=1e-4, atol=1e-6)


def unwrapped_copy(net):
    """A copy of a network with its own class's forward (fp32), the same weights."""
    twin = copy.deepcopy(net)
    twin.__dict__.pop("forward", None)
    twin.__dict__.pop("runs_in_bf16", None)
    return twin


@SCRIPTS
@pytest.mark.parametrize("form", ["plain", "fused", "actor"])
def test_run_in_bf16_is_autocast_around_forward_with_float32_outputs(s, form):
    torch.manual_seed(0)
    if form == "actor":
        net = s.module.Actor(*((s.sizes[0], s.sizes[1]) + s.sizes[2:]))
        args = (torch.randn(5, s.sizes[0]),)
    else:
        net = randomize_vectors(getattr(s, form)(*s.sizes))
        args = inputs(s)
    fp32 = copy.deepcopy(net)
    keys = list(net.state_dict())
    s.module.run_in_bf16(net)
    assert list(net.state_dict()) == keys and net.runs_in_bf16
    out = net(*args)
    outs = out if isinstance(out, tuple) else (out,)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        expected = fp32(*args)
    expected = expected if isinstance(expected, tuple) else (expected,)
    reference = fp32(*args)
    reference = reference if isinstance(reference, tuple) else (reference,)
    for o, e, r in zip(outs, expected, reference, strict=True):
        assert o.dtype == torch.float32
        assert torch.equal(o, e.float()), "exactly what autocast around forward gives (today's --bf16 numbers)"
        assert not torch.equal(o, r), "it did run in bf16"
        torch.testing.assert_close(o, r, **BF16)
    sum(o.sum() for o in outs).backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in net.parameters() if p.requires_grad)
    # the state dict loads both ways, and a deep copy runs on its own weights
    fp32.load_state_dict(net.state_dict())
    twin = copy.deepcopy(net)
    with torch.no_grad():
        for p in twin.parameters():
            p.add_(1.0)
    first = twin(*args)
    first = first[0] if isinstance(first, tuple) else first
    assert not torch.allclose(first, outs[0]) and first.dtype == torch.float32


@SCRIPTS
def test_bf16_agents_wrap_all_three_networks_and_keep_their_state_dict(s):
    agents = {
        bf16: s.agent(10, 2, s.module.Args(critic_hidden_dim=16, actor_hidden_dim=16, bf16=bf16), torch.device("cpu"))
        for bf16 in (False, True)
    }
    for name in ("actor", "critic", "critic_target"):
        assert getattr(getattr(agents[True], name), "runs_in_bf16", False)
        assert not hasattr(getattr(agents[False], name), "runs_in_bf16")
    keys = {
        bf16: {k: list(v) for k, v in agent.state_dict().items() if isinstance(v, dict)}
        for bf16, agent in agents.items()
    }
    assert keys[True] == keys[False]


@SCRIPTS
@pytest.mark.parametrize("form", ["plain", "fused"])
@pytest.mark.parametrize("bf16", [False, True], ids=["fp32", "bf16"])
def test_many_actions_equals_the_loop_over_actions(s, form, bf16):
    torch.manual_seed(0)
    net = randomize_vectors(getattr(s, form)(*s.sizes))
    fp32 = copy.deepcopy(net)
    if bf16:
        s.module.run_in_bf16(net)
    x = torch.randn(5, s.sizes[0])
    acts = torch.rand(4, 5, s.sizes[1]) * 2 - 1
    many = s.many(net, x, acts)
    loop = torch.stack([net(x, acts[m]) for m in range(4)], 1)
    assert many.shape == (2, 4, 5) and many.dtype == torch.float32
    tol = BF16 if bf16 else {}
    torch.testing.assert_close(many, loop, **tol)
    assert not torch.allclose(many, loop.flip(0), **tol), "the heads differ, so a swap would show"
    assert not torch.allclose(many, loop.roll(1, dims=1), **tol), "the actions differ, so a mix-up would show"
    if bf16:
        exact = s.many(fp32, x, acts)
        assert not torch.equal(many, exact), "the value pass runs in bf16 when the network does"
        torch.testing.assert_close(many, exact, **BF16)


@SCRIPTS
def test_the_value_function_is_the_same_with_either_form(s):
    import envs_reset_free

    task = envs_reset_free.TASKS["PointUMaze"]
    in_dim = task.observation_dim + (2 * task.goal_dim if s is SAC else task.goal_dim)
    values, plain_agent = [], None
    for fused in (False, True):
        args = s.module.Args(critic_hidden_dim=16, actor_hidden_dim=16, fused_critic=fused)
        torch.manual_seed(0)
        agent = s.agent(in_dim, task.action_dim, args, torch.device("cpu"))
        if fused:
            agent.actor.load_state_dict(plain_agent.actor.state_dict())
            copy_into(agent.critic, plain_agent.critic, s)
        else:
            plain_agent = agent
            randomize_vectors(agent.critic)
        extra = () if s is SAC else (task.phi_f_of,)
        fn = s.module.make_value_fn(agent, task, 4, 0.99, *extra)
        states = np.random.default_rng(0).normal(size=(6, 5, task.observation_dim))
        torch.manual_seed(1)
        values.append(fn(states[:, 0], states, np.ones((6, 5), bool)))
    np.testing.assert_allclose(values[1], values[0], rtol=1e-5, atol=1e-6)
    assert np.ptp(values[0]) > 0


@SCRIPTS
def test_no_fused_critic_trains(s, tmp_path, monkeypatch):
    """A short run of each script with the plain form (C-learning with --bf16 too), through the
    curriculum's value pass."""
    monkeypatch.chdir(tmp_path)
    built = []

    class Recording(s.agent):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            built.append(self)

    monkeypatch.setattr(s.module, s.agent.__name__, Recording)
    flags = dict(curriculum=True, bf16=True) if s is C_LEARNING else {}
    args = s.module.Args(
        env_id="PointUMaze",
        fused_critic=False,
        total_timesteps=300,
        critic_hidden_dim=32,
        actor_hidden_dim=32,
        batch_size=32,
        curriculum_pool_size=20,
        num_curriculum_goals=5,
        curriculum_update_frequency=1,
        eval_frequency=300,
        num_eval_episodes=1,
        learning_starts=100,
        random_steps=50,
        log_frequency=100,
        **flags,
    )
    run_dir = s.module.train(args)["run_dir"]
    assert built and all(type(a.critic) is s.plain for a in built)
    scalars = read_scalars(run_dir)
    losses = [v for tag, points in scalars.items() if tag.startswith("losses/") for _, v in points]
    assert losses and np.isfinite(losses).all()
    assert scalars.get("curriculum/valued_fraction"), "the value pass ran"


def test_a_run_stopped_by_ctrl_c_stops_bench_speed_instead_of_printing_a_partial_figure(capsys):
    from benchmarks import bench_speed

    class Stopped:  # a script whose run was stopped by SIGINT after a step, as train() reports it
        Args = ibc_sac_continuous.Args

        @staticmethod
        def train(args):
            return {"run_dir": "nowhere", "stopped_by": 2}

    a = SimpleNamespace(env_id="PointUMaze", learning_starts=100, steps=100, seed=1)
    with pytest.raises(SystemExit) as exit_info:
        bench_speed.run("naive", {}, a, module=Stopped)
    assert exit_info.value.code == 130
    assert "interrupted by signal 2 while timing naive: stopped" in capsys.readouterr().err
