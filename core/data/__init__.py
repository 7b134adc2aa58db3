"""Stage 1 — data: roll a policy out and record what PPA needs.

Takes a policy adapter and an env; gives a dataset (latents, head outputs, actions, action
classes, frames) on disk, its discretiser, seeded episode rollouts and 3-D projections of it.
"""
