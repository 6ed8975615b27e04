"""CleanRL-style SAC and TD3 gradient steps in PyTorch on the CPU: the reference `deer bench update`
is compared with (same shapes, same update schedule, same batch size).

Usage: python benches/reference/update.py --algo sac|td3 [--obs 11 --act 3 --hidden 256 --batch 256
       --steps 300 --threads N]
Prints one JSON object: grad_steps_per_s over `--steps` steps after a warm-up of 50.

The networks and the update schedule follow CleanRL's sac_continuous_action.py and
td3_continuous_action.py (v1.0): twin Q networks [obs + act, 256, 256, 1], Adam, SAC with automatic
entropy tuning, policy_frequency 2 (SAC: the actor and temperature step twice every second update;
TD3: actor and targets every second update), soft target updates with tau 0.005 (SAC: every update).
The batch is drawn from a 100k-transition buffer held as torch tensors (random contents), as
CleanRL's ReplayBuffer.sample hands tensors to the update.
"""
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
import shapes  # the shared arguments, beside this file

LOG_STD_MAX, LOG_STD_MIN = 2, -5


class Q(nn.Module):
    def __init__(self, obs, act, h):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(obs + act, h), nn.Linear(h, h), nn.Linear(h, 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        return self.fc3(F.relu(self.fc2(F.relu(self.fc1(x)))))


class SacActor(nn.Module):
    def __init__(self, obs, act, h):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(obs, h), nn.Linear(h, h)
        self.fc_mean, self.fc_logstd = nn.Linear(h, act), nn.Linear(h, act)
        self.register_buffer("action_scale", torch.ones(act))
        self.register_buffer("action_bias", torch.zeros(act))

    def get_action(self, x):
        x = F.relu(self.fc2(F.relu(self.fc1(x))))
        mean, log_std = self.fc_mean(x), torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)
        normal = torch.distributions.Normal(mean, log_std.exp())
        x_t = normal.rsample()
        y_t = torch.tanh(x_t)
        action = y_t * self.action_scale + self.action_bias
        log_prob = normal.log_prob(x_t) - torch.log(self.action_scale * (1 - y_t.pow(2)) + 1e-6)
        return action, log_prob.sum(1, keepdim=True)


class Td3Actor(nn.Module):
    def __init__(self, obs, act, h):
        super().__init__()
        self.fc1, self.fc2, self.fc_mu = nn.Linear(obs, h), nn.Linear(h, h), nn.Linear(h, act)

    def forward(self, x):
        return torch.tanh(self.fc_mu(F.relu(self.fc2(F.relu(self.fc1(x))))))


def soft(target, net, tau):
    for p, tp in zip(net.parameters(), target.parameters()):
        tp.data.copy_(tau * p.data + (1 - tau) * tp.data)


def main():
    ap = shapes.parser()
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    o, ac, h, B, gamma, tau = a.obs, a.act, a.hidden, a.batch, 0.99, 0.005
    n = 100_000
    buf = dict(obs=torch.randn(n, o), act=torch.rand(n, ac) * 2 - 1, rew=torch.randn(n),
               nxt=torch.randn(n, o), done=(torch.rand(n) < 0.01).float())
    q1, q2 = Q(o, ac, h), Q(o, ac, h)
    q1t, q2t = Q(o, ac, h), Q(o, ac, h)
    q1t.load_state_dict(q1.state_dict()); q2t.load_state_dict(q2.state_dict())
    q_opt = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=1e-3)
    if a.algo == "sac":
        actor = SacActor(o, ac, h)
        a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
        log_alpha = torch.zeros(1, requires_grad=True)
        al_opt = torch.optim.Adam([log_alpha], lr=1e-3)
        target_entropy = -float(ac)
    else:
        actor, actor_t = Td3Actor(o, ac, h), Td3Actor(o, ac, h)
        actor_t.load_state_dict(actor.state_dict())
        a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)

    def step(k):
        idx = torch.randint(0, n, (B,))
        s, act, r, s2, d = buf["obs"][idx], buf["act"][idx], buf["rew"][idx], buf["nxt"][idx], buf["done"][idx]
        with torch.no_grad():
            if a.algo == "sac":
                alpha = log_alpha.exp().item()
                na, nlp = actor.get_action(s2)
                qn = torch.min(q1t(s2, na), q2t(s2, na)) - alpha * nlp
            else:
                noise = (torch.randn_like(act) * 0.2).clamp(-0.5, 0.5)
                na = (actor_t(s2) + noise).clamp(-1, 1)
                qn = torch.min(q1t(s2, na), q2t(s2, na))
            y = r + (1 - d) * gamma * qn.view(-1)
        qa, qb = q1(s, act).view(-1), q2(s, act).view(-1)
        loss = F.mse_loss(qa, y) + F.mse_loss(qb, y)
        q_opt.zero_grad(); loss.backward(); q_opt.step()
        if k % 2 == 0:
            if a.algo == "sac":
                for _ in range(2):
                    pi, lp = actor.get_action(s)
                    alpha = log_alpha.exp().item()
                    al = ((alpha * lp) - torch.min(q1(s, pi), q2(s, pi))).mean()
                    a_opt.zero_grad(); al.backward(); a_opt.step()
                    with torch.no_grad():
                        _, lp = actor.get_action(s)
                    alpha_loss = (-log_alpha.exp() * (lp + target_entropy)).mean()
                    al_opt.zero_grad(); alpha_loss.backward(); al_opt.step()
            else:
                al = -q1(s, actor(s)).mean()
                a_opt.zero_grad(); al.backward(); a_opt.step()
                soft(actor_t, actor, tau); soft(q1t, q1, tau); soft(q2t, q2, tau)
        if a.algo == "sac":
            soft(q1t, q1, tau); soft(q2t, q2, tau)

    for k in range(50):
        step(k)
    t0 = time.perf_counter()
    for k in range(a.steps):
        step(k)
    secs = time.perf_counter() - t0
    print(json.dumps({"bench": "update-pytorch", "algo": a.algo, "obs": o, "act": ac, "hidden": h,
                      "batch": B, "steps": a.steps, "threads": torch.get_num_threads(),
                      "torch": torch.__version__, "grad_steps_per_s": a.steps / secs}))


if __name__ == "__main__":
    main()
