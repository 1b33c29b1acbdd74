"""Config section of the GRNN response model of MCTS-GRNN (`planning/local/grnn.py`, §3.3).

The model file holds the trained network and the step and history length it was trained
for (`swagbot train grnn`, `docs/grnn.md`); they must match `planning.local.step_s` and
`planning.local.observed_steps`, which the loader checks. Nothing here is live.
"""

from __future__ import annotations

from swagbot_hw.config.fields import Section, setting


class GrnnSettings(Section):
    """The GRNN response model: which trained model, how many torch threads."""

    model_file: str = setting(
        "",
        "Trained GRNN model file (`swagbot train grnn --out FILE.pt`); empty: the model shipped "
        "in planning/local/models/grnn.pt.",
    )
    torch_threads_count: int = setting(
        1,
        "torch.set_num_threads for the process (set when the model loads): one decoder step "
        "is a few small matrix products, which more threads only slow down.",
        ge=1,
        le=64,
    )
