"""The data layer: writing, recording, converting and reading LeRobot datasets for our policies.

* :mod:`.writer` - atomic dataset writing (:class:`~.writer.DatasetWriter`), features and frames;
* :mod:`.recorder` - scripted-expert recordings (``lerobot-ximitator-record``);
* :mod:`.minari_converter` - D4RL / Minari datasets (``lerobot-ximitator-convert-minari``);
* :mod:`.object_pose` - adding ``observation.object_pose`` to a dataset that lacks it;
* :mod:`.windows`, :mod:`.frame_cache` - the per-feature data windows and the fast reads.

Kept import-free on purpose; import the submodules you need.
"""
