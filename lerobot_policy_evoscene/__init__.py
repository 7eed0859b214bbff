"""Discovery entry point for LeRobot.

LeRobot's ``register_third_party_plugins()`` imports every installed distribution whose name starts
with ``lerobot_policy_``. Importing this package registers the ``evoscene`` policy type and the
simulation-suite env type. It stays light: every LeRobot command imports it. LeRobot imports it before
parsing the command line, so a flat `--policy.<name>` of a field that moved into an option group is
rewritten here to its new name (configuration_evoscene.migrate_flat_cli_args).
"""

import sys

from lerobot_evoscene import *  # noqa: F401,F403
from lerobot_evoscene import __all__  # noqa: F401
from lerobot_evoscene.configuration_evoscene import migrate_flat_cli_args

sys.argv[1:] = migrate_flat_cli_args(sys.argv[1:])
