"""Stage 0 — black boxes: where policies come from and how they are played.

Takes an SB3 zip, an rl-zoo folder or a ``torch.nn.Module`` (or trains one with ``ppa train``);
gives a :class:`~core.agents.policy.PolicyAdapter` splitting ``pi(s) = W f_enc(s) + b``, and the
envs it acts in (wrappers, registry recipes, DAgger teachers, the fast CarRacing renderer).
"""
