"""The command-line programs, one module per console script, named after it.

=====================================  ====================================
command                                module
=====================================  ====================================
``lerobot-ximitator-record``           :mod:`.record`
``lerobot-ximitator-convert-minari``   :mod:`.convert_minari`
``lerobot-ximitator-depth-to-cloud``   :mod:`.depth_to_cloud`
``lerobot-ximitator-add-sim-poses``    :mod:`.add_sim_poses`
``lerobot-ximitator-pose-eval``        :mod:`.pose_eval`
``lerobot-ximitator-viz``              :mod:`.viz`
``lerobot-ximitator-reproduce``        :mod:`.reproduce`
``lerobot-ximitator-push``             :mod:`.push`
=====================================  ====================================

Each holds the command's arguments and its ``main``; the work is done by the library modules they
import. Nothing below this package imports it.
"""
