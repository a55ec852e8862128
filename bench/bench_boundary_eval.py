"""Cost of the sandbox boundary when evaluating a policy: 100 CartPole-v1 episodes, in process vs through it.

The same torch MLP (4-32-2, tanh; weights fixed so that it balances the pole
for long episodes) is evaluated greedily with ``grader.checks.rl.evaluate_policy``
on the same 100 grader-seeded episodes, twice per round, alternating:

- in process: ``predict_probs`` runs in this process;
- through the boundary: the MLP lives in a sandbox; each step of the 100
  lockstep episodes is one plain-data round trip (observations in, action
  probabilities out).

Goal: at most 1.5x. Run: ``.venv/bin/python bench/bench_boundary_eval.py [--rounds 3]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from grader.checks.rl import evaluate_policy, greedy_from_probs
from grader.course.config import Limits
from grader.sandbox.host import SandboxHost, SandboxPolicy

POLICY_CODE = '''
import numpy as np
import torch
torch.set_num_threads(1)
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(4, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2))
with torch.no_grad():
    for p in net.parameters():
        p.mul_(0.01)
    net[0].weight[0] = torch.tensor([0.0, 0.0, 5.0, 1.0])   # hidden unit 0 ~ tanh(5 theta + omega)
    net[2].weight[1, 0] = 10.0                            # push right when the pole falls right
    net[2].weight[0, 0] = -10.0

def predict_probs(states):
    with torch.no_grad():
        logits = net(torch.as_tensor(np.asarray(states), dtype=torch.float32))
        return torch.softmax(logits, dim=1).numpy()
'''


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    local_ns: dict = {}
    exec(POLICY_CODE, local_ns)
    with SandboxHost(SandboxPolicy(preload=("numpy", "torch"))) as host:
        box = host.spawn(Limits())
        reply = box.request({"op": "run_cell", "code": POLICY_CODE, "label": "1"}, timeout=120)
        if reply.get("error"):
            raise SystemExit(reply["error"])

        def remote(states: np.ndarray):
            r = box.request({"op": "call", "target": "predict_probs", "args": [states]}, timeout=30)
            return r["value"]

        inside, across = [], []
        for r in range(args.rounds):
            for mode in (("in", "across") if r % 2 == 0 else ("across", "in")):
                fn = local_ns["predict_probs"] if mode == "in" else remote
                t = time.perf_counter()
                res = evaluate_policy(greedy_from_probs(fn), "CartPole-v1", seed=2026, n_episodes=args.episodes)
                (inside if mode == "in" else across).append((time.perf_counter() - t, res))
        box.close()
    ti = statistics.median(t for t, _ in inside)
    ta = statistics.median(t for t, _ in across)
    same = all(np.array_equal(a.returns, inside[0][1].returns) for _, a in across)
    steps = int(inside[0][1].lengths.sum())
    print(f"CartPole-v1, {args.episodes} episodes in lockstep, {steps} env steps, mean return "
          f"{inside[0][1].mean:.1f} (identical returns both ways: {same}); medians of {args.rounds} rounds:")
    print(f"  in process:           {ti:.3f} s")
    print(f"  through the boundary: {ta:.3f} s  ({int(inside[0][1].lengths.max())} round trips)")
    print(f"  ratio boundary / in-process: {ta / ti:.2f}x  (goal <= 1.5x)")


if __name__ == "__main__":
    main()
