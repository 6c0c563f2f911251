"""The digital feel computer: state and inputs in, command out (pure code)."""

from loader_rt.feel.computer import FeelOutput, FeelParams, FeelState, step

__all__ = ["FeelOutput", "FeelParams", "FeelState", "step"]
