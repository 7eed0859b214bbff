"""Discovery entry point for LeRobot.

LeRobot's ``register_third_party_plugins()`` imports every installed distribution whose name starts
with ``lerobot_policy_``. Importing this package registers the ``evoscene`` policy type and the
simulation-suite env type. It stays light: every LeRobot command imports it.
"""

from lerobot_evoscene import *  # noqa: F401,F403
from lerobot_evoscene import __all__  # noqa: F401
