"""Shared test set-up: one torch thread (2-core CI), headless matplotlib, rlcore env ids."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import torch
from hypothesis import settings

import envs  # noqa: F401  (registers rlcore/* ids)

torch.set_num_threads(1)

# Hypothesis: the same examples on every run and machine (no random seed, no example
# database carried between runs), so a CI failure reproduces locally.
settings.register_profile("rlcore", derandomize=True, database=None)
settings.load_profile("rlcore")
