from sb3_agdqn.agdqn.agdqn import AGDQN
from sb3_agdqn.agdqn.policies import (
    AGDQNPolicy,
    CnnPolicy,
    DARQNPolicy,
    DRQNPolicy,
    MlpDRQNPolicy,
    MlpPolicy,
)

__all__ = ["AGDQN", "AGDQNPolicy", "CnnPolicy", "DARQNPolicy", "DRQNPolicy", "MlpDRQNPolicy", "MlpPolicy"]
