"""``lerobot-eval`` with LeRobot's MetaWorld env capped at fewer steps per episode (tests only).

    python tests/capped_eval.py <max_steps> <lerobot-eval arguments>

LeRobot's ``--env.type=metaworld`` ends an episode only on success or after MetaWorld's 500 steps:
``MetaworldEnv`` sets ``_max_episode_steps = 500`` and its config's ``episode_length`` is not passed on.
At 480x480 rendering on the CPU that is minutes per episode. This sets the attribute after each env is
made (where lerobot-eval's rollout reads it, ``env.call("_max_episode_steps")``), then runs lerobot-eval's
own ``main``: the rest is the stock code path.
"""

from __future__ import annotations

import sys

import lerobot.envs.metaworld as lerobot_metaworld
from lerobot.scripts.lerobot_eval import main


def cap(max_steps: int) -> None:
    make = lerobot_metaworld.MetaworldEnv.__init__

    def capped_init(self, *args, **kwargs):
        make(self, *args, **kwargs)
        self._max_episode_steps = max_steps

    lerobot_metaworld.MetaworldEnv.__init__ = capped_init


if __name__ == "__main__":
    cap(int(sys.argv[1]))
    sys.argv = ["lerobot-eval", *sys.argv[2:]]
    main()
