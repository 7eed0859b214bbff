"""EvoScene-VLA for LeRobot.

Importing the package registers the `evoscene` policy type (EvoSceneConfig) and the `evoscene_fetch`
env type. It stays light: models, mujoco and transformers load only when used.
"""

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
from lerobot_evoscene.envs import EvoSceneFetchEnvConfig

__all__ = ["EvoSceneConfig", "EvoSceneFetchEnvConfig"]
