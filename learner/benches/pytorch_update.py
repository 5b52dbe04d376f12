#!/usr/bin/env python3
"""The learner's update in PyTorch, as the reference `tenon bench learner` is held to (issue 20).

The same update as `learner::update::QLearner::update`: the paper's Q-network (two LSTM layers
7 -> H1 -> H2 and a linear head, PyTorch's own nn.LSTM and nn.Linear), online and target forward
over a batch of B sequences of T steps plus the bootstrap input, double-DQN one-step targets
(gamma 0.99), the Huber loss (kappa 1) over the trained steps, backward through time, clipping
by global norm (10) and Adam (lr 1e-3). Inputs are random, as in `tenon bench learner`.

    python3 learner/benches/pytorch_update.py --threads 1 --batch 64 --length 300

Prints one JSON line like the Rust benchmark's.
"""

import argparse
import json
import time

import torch
from torch import nn


class QNet(nn.Module):
    def __init__(self, inputs, h1, h2, actions):
        super().__init__()
        self.lstm1 = nn.LSTM(inputs, h1)
        self.lstm2 = nn.LSTM(h1, h2)
        self.head = nn.Linear(h2, actions)

    def forward(self, x):
        y, _ = self.lstm1(x)
        y, _ = self.lstm2(y)
        return self.head(y)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--length", type=int, default=300)
    p.add_argument("--hidden", default="20,15")
    p.add_argument("--actions", type=int, default=5)
    p.add_argument("--updates", type=int, default=0, help="0: about 10 s worth")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(7)
    h1, h2 = (int(v) for v in a.hidden.split(","))
    online = QNet(7, h1, h2, a.actions)
    target = QNet(7, h1, h2, a.actions)
    target.load_state_dict(online.state_dict())
    opt = torch.optim.Adam(online.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
    T, B, A = a.length, a.batch, a.actions
    x = torch.randn(T + 1, B, 7)
    actions = torch.randint(0, A, (T, B))
    rewards = torch.zeros(T, B)
    rewards[-1] = 0.5
    dones = torch.zeros(T, B)
    dones[-1] = 1.0

    def update():
        q = online(x)  # [T+1, B, A]
        with torch.no_grad():
            qt = target(x)
            a_star = q[1:].argmax(-1, keepdim=True)
            boot = qt[1:].gather(-1, a_star).squeeze(-1)
            y = rewards + 0.99 * (1.0 - dones) * boot
        qa = q[:-1].gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        loss = nn.functional.huber_loss(qa, y, delta=1.0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(online.parameters(), 10.0)
        opt.step()

    for _ in range(5):
        update()
    n = a.updates
    if n == 0:
        t0 = time.perf_counter()
        update()
        n = max(10, int(10.0 / (time.perf_counter() - t0)))
    t0 = time.perf_counter()
    for _ in range(n):
        update()
    wall = time.perf_counter() - t0
    print(json.dumps({
        "bench": "learner-pytorch",
        "torch": torch.__version__,
        "threads": a.threads,
        "batch": B,
        "sequence_length": T,
        "hidden": [h1, h2],
        "updates": n,
        "updates_per_s": n / wall,
        "steps_per_s": n * B * T / wall,
    }))


if __name__ == "__main__":
    main()
