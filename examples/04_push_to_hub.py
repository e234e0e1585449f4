"""Push a trained checkpoint to the Hugging Face Hub with its model card and measured success rate.

Log in first (``huggingface-cli login``, or set ``HF_TOKEN``). Two ways:

* at the end of training: ``lerobot-train ... --policy.push_to_hub=true --policy.repo_id=<user>/<name>``
  (LeRobot's push; the card describes the method, the data and how to evaluate, without results);
* afterwards, with lerobot-eval's results on the card (this script, or the same from the shell:
  ``lerobot-ximitator-push --checkpoint=... --repo_id=... --eval_info=.../eval_info.json``).

Anyone can then load it with ``--policy.path=<user>/<name>`` in lerobot-eval, lerobot-train and
lerobot-ximitator-pose-eval.

    python examples/04_push_to_hub.py --checkpoint=outputs/example_01/train/checkpoints/last/pretrained_model \
        --eval_info=outputs/example_01/eval/eval_info.json --repo_id=<user>/x_dp3_door_open
"""

import argparse

from lerobot_ximitator.cli.push import PushConfig, push_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--repo_id", required=True)
    ap.add_argument("--eval_info", default=None)
    ap.add_argument("--private", action="store_true")
    args = ap.parse_args()
    push_checkpoint(
        PushConfig(
            checkpoint=args.checkpoint,
            repo_id=args.repo_id,
            eval_info=args.eval_info,
            private=args.private or None,
        )
    )
    print(f"pushed: https://huggingface.co/{args.repo_id}")


if __name__ == "__main__":
    main()
