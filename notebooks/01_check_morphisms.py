# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 01 · Are the morphisms function-preserving? (Fig 3.2, Fig 3.3)
#
# **Reads:** nothing (collects Room observations with random actions and trains a PPO agent briefly).
# **Writes** to `growlib.paths.figures_dir(scale)`:
# `morph_deviation.csv` (max / mean output deviation of Net2DeeperNet and Net2WiderNet by size and noise),
# `morph_kl.csv` (action-distribution KL and value change of a trained agent, before vs after growth),
# `fig3_2_deeper.{png,pdf}`, `fig3_3_wider_in.{png,pdf}`, `fig3_3_wider_out.{png,pdf}` (weights before / after).
# The trained agent is kept under `data/<scale>/morph_check/`.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Figures are shown inline under their cell as well as
# saved (PNG + PDF) to `figures_dir(scale)`; tables are displayed and saved as CSV + LaTeX.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full
n_obs: int = 256  # Room observations (random actions, held-out levels) fed through the networks
train_steps: int = 1024  # PPO steps before growing the agent (a brief training, not a solved task)

# %%
import pandas as pd
import torch
from stable_baselines3 import PPO

from growlib import plots
from growlib.envs import collect_observations, make_vec_env
from growlib.morph import action_kl, grow_agent, morphism_deviations, net2deeper, net2wider, policy_outputs
from growlib.nets import Arch, GrowableMLP, build_ppo
from growlib.params import PPOParams
from growlib.paths import data_dir, figures_dir

out, room = figures_dir(scale), "Room-Random-10x10"
obs = collect_observations(room, n_obs)

# %% [markdown]
# ## A briefly trained agent (depth 2, width 512)
# Its preprocessing turns the real observations into the 512 features that every extractor below gets.

# %%
params = PPOParams.for_env(room, n_envs=2, n_steps=128, batch_size=64, n_epochs=4)
model = build_ppo(room, Arch.static(2, 512), params, seed=0)
model.learn(train_steps)
agent_path = data_dir(scale) / "morph_check" / "agent.zip"
model.save(agent_path)
with torch.no_grad():
    features = model.policy.features_extractor.pre(model.policy.obs_to_tensor(obs)[0])  # (n_obs, 512)

# %% [markdown]
# ## Output deviation of the extractor alone
# Fresh extractors of each size; Net2DeeperNet has no noise (one row per size), Net2WiderNet (factor 2) is
# shown at noise 0, 0.01 and 0.1 (the protocol's value) and needs depth >= 2.

# %%
sizes = {"widths": (64, 512), "depths": (1, 2, 3, 4), "noises": (0.0, 0.01, 0.1)}
deviation = pd.DataFrame(morphism_deviations(features, **sizes))
deviation.to_csv(out / "morph_deviation.csv", index=False)
deviation.pivot_table(index=["op", "noise"], columns=["width", "depth"], values="max_abs")

# %% [markdown]
# ## The trained agent before vs after growth
# KL(before || after) of the action distribution and the largest value change, on the same observations.

# %%
rows = []
for op, noise in [("deeper", 0.0), ("wider", 0.0), ("wider", 0.01), ("wider", 0.1)]:
    agent = PPO.load(agent_path, env=make_vec_env(room, params.n_envs), device="cpu")
    before, v0 = policy_outputs(agent, obs)
    report = grow_agent(agent, op, noise=noise, generator=torch.Generator().manual_seed(0))
    after, v1 = policy_outputs(agent, obs)
    kl = action_kl(before, after)
    rows.append({"op": op, "noise": noise, "arch_after": str(report.after.sizes), "kl_mean": kl.mean().item(),
                 "kl_max": kl.max().item(), "value_max_abs": (v1 - v0).abs().max().item()})
kl_table = pd.DataFrame(rows)
kl_table.to_csv(out / "morph_kl.csv", index=False)
kl_table

# %% [markdown]
# ## Weights before and after (Fig 3.2 / 3.3)
# A 2-layer extractor of width 8, so that the identity layer and the split units are visible.
# Net2WiderNet at noise 0: copied rows (incoming weights) and halved columns (outgoing weights).

# %%
torch.manual_seed(0)
small = GrowableMLP(8, (8, 8))
deeper, (wider, _) = net2deeper(small), net2wider(small, 2, noise=0.0, generator=torch.Generator().manual_seed(0))
layer = {name: [lin.weight.detach().numpy() for lin in m.layers] for name, m in
         [("small", small), ("deeper", deeper), ("wider", wider)]}
titles = ("last layer", "new layer (Net2Deeper)")
fig, _ = plots.morphism_weights(layer["small"][1], layer["deeper"][2], titles=titles)
plots.save(fig, out / "fig3_2_deeper", scale)
titles = ("layer 1 before", "layer 1 after (Net2Wider)")
fig, _ = plots.morphism_weights(layer["small"][0], layer["wider"][0], titles=titles)
plots.save(fig, out / "fig3_3_wider_in", scale)
titles = ("layer 2 before", "layer 2 after (Net2Wider)")
fig, _ = plots.morphism_weights(layer["small"][1], layer["wider"][1], titles=titles)
plots.save(fig, out / "fig3_3_wider_out", scale)
