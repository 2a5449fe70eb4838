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
# # 00 · The environments (Fig 2.1, Fig 4.1)
#
# **Reads:** nothing (builds the seeded environments of `growlib.envs`).
# **Writes** to `growlib.paths.figures_dir(scale)`:
# `fig2_1_rooms.{png,pdf}` (the three rooms side by side, thesis Fig 2.1),
# `tab_envs.{csv,tex}` (observation / action space and episode limit of every environment),
# `env_throughput.csv` (raw env steps per second under random actions).
# It also prints the `chars` observation of a 10x10 room cropped to the room (thesis Fig 4.1).
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Figures are shown inline under their cell as well as
# saved (PNG + PDF) to `figures_dir(scale)`; tables are displayed and saved as CSV + LaTeX.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from growlib import plots
from growlib.envs import ENVS, RANDOM_STEPS, make_env, random_steps_per_second, render_room, room_crop, room_text
from growlib.paths import figures_dir

out = figures_dir(scale)
rooms = ["Room-Random-10x10", "Room-Monster-10x10", "Room-Random-15x15"]

# %% [markdown]
# ## The rooms (Fig 2.1)
# Held-out level 0 of each room: `@` is the agent, `>` the goal (stairs down); the Monster room has one
# random monster.

# %%
fig, axes = plt.subplots(1, len(rooms), figsize=(10, 3.6), layout="constrained")
for ax, name in zip(axes, rooms, strict=True):
    ax.imshow(render_room(name, seed=0))
    ax.set_title(name)
    ax.axis("off")
plots.save(fig, out / "fig2_1_rooms", scale)

# %% [markdown]
# ## The observation (Fig 4.1)
# The agent sees the full 21x79 `chars` map; here it is cropped to the room (one blank cell of margin),
# as characters and as the integer codes the preprocessing one-hot encodes.

# %%
chars, _ = make_env("Room-Random-10x10", "heldout").reset()
print(room_text(chars, margin=1))
with np.printoptions(linewidth=120):
    print(room_crop(chars, margin=1))

# %% [markdown]
# ## Spaces and episode limits

# %%
rows = []
for name, spec in ENVS.items():
    env = make_env(name)
    rows.append({"environment": name, "observation space": str(env.observation_space),
                 "action space": str(env.action_space), "episode limit": spec.max_episode_steps})
    env.close()
table = pd.DataFrame(rows).set_index("environment")
plots.table_to_files(table, out / "tab_envs", caption="Environments: spaces and episode limits.")
table

# %% [markdown]
# ## Raw env throughput (one process, random actions, resets included)

# %%
steps = RANDOM_STEPS[scale]
speed = pd.DataFrame(
    [{"environment": name, "steps": steps, "steps_per_s": random_steps_per_second(name, steps)} for name in ENVS]
).set_index("environment")
speed.to_csv(out / "env_throughput.csv")
speed.round(0)
