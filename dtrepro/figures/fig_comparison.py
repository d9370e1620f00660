"""Placeholder until the figure module lands."""


def render(cfg, sim_dir, writer) -> None:
    return None
