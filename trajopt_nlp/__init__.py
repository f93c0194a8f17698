"""trajopt-nlp: goal-conditioned human motion prediction (GRU dynamics + CasADi NLP)."""

from trajopt_nlp.data import Motion, MotionFileError, Skeleton, StateLayout, load_motion

__all__ = ["Motion", "MotionFileError", "Skeleton", "StateLayout", "load_motion"]
__version__ = "0.1.0"
