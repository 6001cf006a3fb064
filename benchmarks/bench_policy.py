"""Decision latency of the diffusion proposal actor (K candidates per AUV, one batched pass).

One proposal = ``DiffusionActor(td)``: state MLP + time MLP once, then ``n_steps`` U-Net passes over
``envs x n_auv x K`` rows. One decision (the ``policy`` rows) = the trained agent's whole policy as
``make_agent`` builds it from the default config, on the data-collection env's history-encoded state:
the Gaussian-prior preconditioned proposals and the twin critics' selection among them. Prints the median over ``--repeats`` (after warm-up) for the default
U-Net and, measured in the same run and interleaved round-robin (machines here are shared and
noisy), a naive baseline built with the same class: 256/512 channels, k = 5, and a sampler that
re-runs the full ``denoiser(x_t, t, state)`` (state MLP, time MLP, FiLM) at every step.

    python benchmarks/bench_policy.py                 # one thread, 1 env x 2 AUVs x K=5
    python benchmarks/bench_policy.py --horizon 4 --profile --no-policy   # other shapes: the bare actors only
    python benchmarks/bench_policy.py --compile --no-naive   # + the compiled sampler body (DiffusionActor(compile=True))
    python benchmarks/bench_policy.py --no-policy            # the bare proposal actor only
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from oceandiv.modules.diffusion_actor import DiffusionActor
from oceandiv.modules.unet1d import ConditionalUnet1D


class NaiveActor(DiffusionActor):
    """The same sampler with the straightforward per-step denoiser call (no cached conditioning)."""

    def propose(self, state, *, noise=None, return_stages=None):
        net, k = self.denoiser, self.n_candidates
        lead = state.shape[:-1]
        rows = state.reshape(-1, state.shape[-1]).repeat_interleave(k, dim=0)

        def denoise(x_t, t):
            return net(x_t, torch.full((x_t.shape[0],), t, dtype=torch.long, device=x_t.device), rows)

        x = self.schedule.sample(
            denoise, (rows.shape[0], net.horizon, net.action_dim), self.n_steps, self.method,
            generator=self.generator(rows.device), noise_scale=self.noise_scale, eta=self.eta, clip=self.clip,
        )
        return x.view(*lead, k, net.horizon, net.action_dim)


def make_td(n_envs: int, n_auv: int, obs_dim: int) -> TensorDict:
    batch = [] if n_envs == 1 else [n_envs]
    obs = torch.randn(*batch, n_auv, obs_dim, generator=torch.Generator().manual_seed(0))
    return TensorDict({"agents": TensorDict({"observation": obs}, [*batch, n_auv])}, batch)


def agent_policy(n_envs: int, n_steps: int, method: str, compile: bool):
    """The default agent's policy (``make_agent``) and a reset state of a data-collection env of
    ``n_envs`` envs: what the collector calls once per step."""
    from oceandiv.config import compose_config
    from oceandiv.training.builders import keys_for, make_agent, make_env, make_transformed_env

    cfg = compose_config(["agent=diffusion_td3", "device=cpu", f"agent.diffusion.n_steps={n_steps}",
                          f"agent.diffusion.method={method}", f"agent.diffusion.compile={str(compile).lower()}"])
    base = make_env(cfg, n_envs=n_envs, seed=0, device="cpu")
    keys = keys_for(base)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys)
    agent = make_agent(cfg["agent"], env, keys, seed=0)
    return agent.policy, env.reset()


def time_cases(cases: dict, repeats: int, warmup: int) -> dict[str, float]:
    """Median wall time (ms) per case; cases are run round-robin so load drift hits all alike."""
    for fn in cases.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            samples[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(v) for name, v in samples.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obs-dim", type=int, default=294,
                   help="state dim of the bare actors: 24 obs x (1 + 10 history) + 10 x 3 actions, as the env's")
    p.add_argument("--action-dim", type=int, default=3)
    p.add_argument("--horizon", type=int, default=1)
    p.add_argument("--n-auv", type=int, default=2)
    p.add_argument("--candidates", type=int, default=5)
    p.add_argument("--channels", type=int, nargs=2, default=(64, 128))
    p.add_argument("--batch-envs", type=int, default=64)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-naive", action="store_true", help="skip the 256/512 baseline")
    p.add_argument("--no-policy", action="store_true", help="skip the whole agent policy (proposal + selection)")
    p.add_argument("--profile", action="store_true", help="torch.profiler op table of one 50-step decision")
    p.add_argument("--compile", action="store_true",
                   help="also time the default U-Net with its sampler body compiled (compile=True), interleaved")
    args = p.parse_args()
    geometry = ("obs_dim", "action_dim", "horizon", "n_auv", "candidates", "channels")
    same = lambda v: tuple(v) if isinstance(v, (list, tuple)) else v  # noqa: E731  (--channels parses to a list)
    changed = [g for g in geometry if same(getattr(args, g)) != same(p.get_default(g))]
    if changed and not args.no_policy:  # the policy rows are the default agent's, not these shapes
        p.error(f"--{changed[0].replace('_', '-')} changes the bare actors only; the policy rows are the default "
                "agent's: add --no-policy")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    def actor(cls, channels, kernel, n_steps, method, compile=False):
        net = ConditionalUnet1D(args.action_dim, args.horizon, args.obs_dim, channels=channels, kernel_size=kernel)
        return cls(net, n_candidates=args.candidates, n_steps=n_steps, method=method, seed=0,
                   compile=compile).eval()

    one = make_td(1, args.n_auv, args.obs_dim)
    many = make_td(args.batch_envs, args.n_auv, args.obs_dim)
    settings = [(50, "ddpm"), (50, "ddim"), (10, "ddim")]
    cases = {}
    for n_steps, method in settings:
        a = actor(DiffusionActor, tuple(args.channels), 3, n_steps, method)
        cases[f"default {method}-{n_steps} 1 env"] = lambda a=a: a(one.clone(False))
        cases[f"default {method}-{n_steps} {args.batch_envs} envs"] = lambda a=a: a(many.clone(False))
        if args.compile:
            c = actor(DiffusionActor, tuple(args.channels), 3, n_steps, method, compile=True)
            for n_envs, td in ((1, one), (args.batch_envs, many)):
                t0 = time.perf_counter()
                c(td.clone(False))  # the first call of a shape compiles it (the same graph for every step count)
                print(f"# compile + first decision, {method}-{n_steps}, {n_envs} env(s): "
                      f"{time.perf_counter() - t0:.1f} s", flush=True)
            cases[f"compiled {method}-{n_steps} 1 env"] = lambda c=c: c(one.clone(False))
            cases[f"compiled {method}-{n_steps} {args.batch_envs} envs"] = lambda c=c: c(many.clone(False))
        if not args.no_policy:
            for compiled in (False, True) if args.compile else (False,):
                label = "compiled policy" if compiled else "policy"
                for n_envs in (1, args.batch_envs):
                    pol, td = agent_policy(n_envs, n_steps, method, compiled)
                    if compiled:
                        pol(td.clone(False))  # compiles the shape
                    cases[f"{label} {method}-{n_steps} {n_envs} env{'s' if n_envs > 1 else ''}"] = (
                        lambda pol=pol, td=td: pol(td.clone(False)))
        if not args.no_naive:
            for name, cls in (("naive-width", DiffusionActor), ("naive", NaiveActor)):
                b = actor(cls, (256, 512), 5, n_steps, method)
                cases[f"{name} {method}-{n_steps} 1 env"] = lambda b=b: b(one.clone(False))

    ms = time_cases(cases, args.repeats, args.warmup)
    rows = args.n_auv * args.candidates
    print(f"# threads={torch.get_num_threads()} obs_dim={args.obs_dim} A={args.action_dim} H={args.horizon} "
          f"K={args.candidates} n_auv={args.n_auv} channels={tuple(args.channels)}; median of {args.repeats}")
    print(f"{'case':40s} {'rows':>6s} {'ms/decision':>12s} {'us/step':>9s} {'x vs default 1 env':>19s} "
          f"{'compiled / eager':>17s}")
    for name, value in ms.items():
        n_envs = args.batch_envs if name.endswith(f"{args.batch_envs} envs") else 1
        setting = next(t for t in name.split() if t.split("-")[-1].isdigit())  # e.g. ddpm-50
        n_steps = int(setting.split("-")[1])
        ref = ms[f"default {setting} 1 env"]
        eager = None
        if name.startswith("compiled "):
            eager = ms.get(name.replace("compiled policy ", "policy ", 1) if "policy" in name
                           else name.replace("compiled ", "default ", 1))
        vs_eager = f"{value / eager:17.2f}" if eager else f"{'':17s}"
        print(f"{name:40s} {rows * n_envs:6d} {value:12.2f} {value / n_steps * 1e3:9.0f} {value / ref:19.2f} {vs_eager}")

    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        a = actor(DiffusionActor, tuple(args.channels), 3, 50, "ddpm")
        a(one.clone(False))
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(5):
                a(one.clone(False))
        print("\n# torch.profiler, 5 decisions of default ddpm-50, 1 env (op self time)")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))


if __name__ == "__main__":
    main()
