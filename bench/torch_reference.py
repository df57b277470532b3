"""MN-MD3+BC in PyTorch, for comparing `visor bench train` against the same algorithm.

Two variants, both the algorithm of core/src/algo/trainer.rs (M critics with a mean target,
target policy smoothing, critic loss summed over critics, actor every 2 steps with the paper's
eq. 9 weighting, soft updates):

  plain  - as a user would write it: M separate nn.Sequential critics, torch.optim.Adam.
  fused  - the M critics as one stacked module (torch.baddbmm over [M, in, out] weights), a
           single fused Adam per network, optionally torch.compile on the step.

Usage: python3 bench/torch_reference.py [--batch 8,256] [--critics 3] [--steps 2000]
                                        [--threads 2] [--compile] [--json]
Prints steps/s per variant and configuration (JSON with --json, for bench/compare.sh).
"""
import argparse
import copy
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

S, A, H = 9, 3, 256  # puma560 state and action sizes, TD3+BC's hidden width


def mlp(i, o, out_act=None):
    layers = [nn.Linear(i, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU(), nn.Linear(H, o)]
    if out_act:
        layers.append(out_act)
    return nn.Sequential(*layers)


class StackedLinear(nn.Module):
    """M independent Linear layers as one batched matmul."""

    def __init__(self, m, i, o):
        super().__init__()
        bound = 1.0 / i ** 0.5
        self.w = nn.Parameter(torch.empty(m, i, o).uniform_(-bound, bound))
        self.b = nn.Parameter(torch.empty(m, 1, o).uniform_(-bound, bound))

    def forward(self, x):  # x: [M, B, i]
        return torch.baddbmm(self.b, x, self.w)


class StackedCritic(nn.Module):
    def __init__(self, m):
        super().__init__()
        self.m = m
        self.l1, self.l2, self.l3 = StackedLinear(m, S + A, H), StackedLinear(m, H, H), StackedLinear(m, H, 1)

    def forward(self, s, a):  # -> [M, B]
        x = torch.cat([s, a], 1).expand(self.m, -1, -1)
        return self.l3(F.relu(self.l2(F.relu(self.l1(x))))).squeeze(-1)


def make_data(n=30000):
    g = torch.Generator().manual_seed(0)
    return (torch.randn(n, S, generator=g), torch.rand(n, A, generator=g) * 2 - 1,
            -torch.rand(n, 1, generator=g), torch.randn(n, S, generator=g))


def run_plain(batch, m, steps, lam=5 / 7):
    s_all, a_all, r_all, s2_all = make_data()
    actor = mlp(S, A, nn.Tanh())
    actor_t = copy.deepcopy(actor)
    critics = [mlp(S + A, 1) for _ in range(m)]
    critics_t = [copy.deepcopy(c) for c in critics]
    a_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    c_opt = torch.optim.Adam([p for c in critics for p in c.parameters()], lr=3e-4)

    def step(it):
        idx = torch.randint(0, s_all.shape[0], (batch,))
        s, a, r, s2 = s_all[idx], a_all[idx], r_all[idx], s2_all[idx]
        with torch.no_grad():
            noise = (torch.randn_like(a) * 0.2).clamp(-0.5, 0.5)
            a2 = (actor_t(s2) + noise).clamp(-1, 1)
            sa2 = torch.cat([s2, a2], 1)
            y = r + 0.99 * torch.stack([c(sa2) for c in critics_t]).mean(0)
        sa = torch.cat([s, a], 1)
        c_loss = sum(F.mse_loss(c(sa), y) for c in critics)
        c_opt.zero_grad()
        c_loss.backward()
        c_opt.step()
        if it % 2 == 0:
            pi = actor(s)
            spi = torch.cat([s, pi], 1)
            q = torch.stack([c(spi) for c in critics]).mean(0)
            a_loss = -lam * q.mean() / q.abs().mean().detach() + (1 - lam) * ((pi - a) ** 2).sum(1).mean()
            a_opt.zero_grad()
            a_loss.backward()
            a_opt.step()
            with torch.no_grad():
                for net, tgt in [(actor, actor_t)] + list(zip(critics, critics_t)):
                    for p, pt in zip(net.parameters(), tgt.parameters()):
                        pt.mul_(0.995).add_(p, alpha=0.005)

    return timed(step, steps)


def run_fused(batch, m, steps, compile_step=False, lam=5 / 7):
    s_all, a_all, r_all, s2_all = make_data()
    actor = mlp(S, A, nn.Tanh())
    actor_t = copy.deepcopy(actor)
    critic = StackedCritic(m)
    critic_t = copy.deepcopy(critic)
    kw = {"fused": True} if "fused" in torch.optim.Adam.__init__.__code__.co_varnames else {}
    a_opt = torch.optim.Adam(actor.parameters(), lr=3e-4, **kw)
    c_opt = torch.optim.Adam(critic.parameters(), lr=3e-4, **kw)
    a_params, at_params = list(actor.parameters()), list(actor_t.parameters())
    c_params, ct_params = list(critic.parameters()), list(critic_t.parameters())

    def critic_step(s, a, r, s2):
        with torch.no_grad():
            noise = (torch.randn_like(a) * 0.2).clamp(-0.5, 0.5)
            a2 = (actor_t(s2) + noise).clamp(-1, 1)
            y = r.squeeze(1) + 0.99 * critic_t(s2, a2).mean(0)
        c_loss = ((critic(s, a) - y) ** 2).mean(1).sum()
        c_opt.zero_grad(set_to_none=True)
        c_loss.backward()
        c_opt.step()

    def actor_step(s, a):
        for p in c_params:
            p.requires_grad_(False)  # only the critics' input gradients are needed
        pi = actor(s)
        q = critic(s, pi).mean(0)
        a_loss = -lam * q.mean() / q.abs().mean().detach() + (1 - lam) * ((pi - a) ** 2).sum(1).mean()
        a_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        a_opt.step()
        for p in c_params:
            p.requires_grad_(True)
        with torch.no_grad():
            torch._foreach_lerp_(at_params, a_params, 0.005)
            torch._foreach_lerp_(ct_params, c_params, 0.005)

    if compile_step:
        critic_step = torch.compile(critic_step)
        actor_step = torch.compile(actor_step)

    def step(it):
        idx = torch.randint(0, s_all.shape[0], (batch,))
        s, a, r, s2 = s_all[idx], a_all[idx], r_all[idx], s2_all[idx]
        critic_step(s, a, r, s2)
        if it % 2 == 0:
            actor_step(s, a)

    return timed(step, steps)


def timed(step, steps):
    warm = max(steps // 10, 20)
    for i in range(warm):
        step(i)
    t0 = time.perf_counter()
    for i in range(steps):
        step(i)
    return steps / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", default="8,256")
    ap.add_argument("--critics", default="3")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--compile", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for b in map(int, args.batch.split(",")):
        for m in map(int, args.critics.split(",")):
            rows.append({"variant": "plain", "batch": b, "critics": m, "steps_per_s": run_plain(b, m, args.steps)})
            rows.append({"variant": "fused", "batch": b, "critics": m, "steps_per_s": run_fused(b, m, args.steps)})
            if args.compile:
                rows.append({"variant": "fused+compile", "batch": b, "critics": m,
                             "steps_per_s": run_fused(b, m, args.steps, compile_step=True)})
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"torch {torch.__version__}, {args.threads} threads")
        for r in rows:
            print(f"{r['variant']:<14} batch {r['batch']:>4} critics {r['critics']}  {r['steps_per_s']:8.1f} steps/s")


if __name__ == "__main__":
    main()
