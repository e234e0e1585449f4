"""The Hub's network boundary, replaced by folders: what the real upload code sends lands on disk.

``install(root)`` patches the ``HfApi`` methods that LeRobot's and huggingface_hub's push code ends in
(``create_repo``, ``upload_folder``, ``upload_file``, tags, branches), so every layer above them runs
unchanged. Uploads go to ``root/<repo_type>/<user>/<name>/`` (the repo's files after the last commit)
and each call is logged in ``root/calls.jsonl``. ``populate_cache`` then writes a captured model repo into
a Hub cache in the layout ``huggingface_hub`` writes (``models--user--name/{blobs,snapshots,refs}``), so
``--policy.path=<user>/<name>`` loads it with ``HF_HUB_OFFLINE=1``.

Usable in-process (``install(root)``) and in a subprocess: ``python tests/hub_capture.py <root> <module or
script.py> <args...>`` installs the capture, then runs the module (or script) as ``__main__`` with
``sys.argv = [module, *args]``.
"""

from __future__ import annotations

import hashlib
import json
import os
import runpy
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace


def _log(root: Path, **call) -> None:
    with open(root / "calls.jsonl", "a") as f:
        f.write(json.dumps(call, default=str) + "\n")


def _repo_dir(root: Path, repo_id: str, repo_type: str | None) -> Path:
    return root / (repo_type or "model") / repo_id


def install(root: str | Path) -> None:
    """Replace the Hub's network calls with writes under ``root`` (for the rest of this process)."""
    import huggingface_hub.repocard
    from huggingface_hub import HfApi
    from huggingface_hub.hf_api import RepoUrl
    from huggingface_hub.utils import filter_repo_objects

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)

    def commit(repo_id: str, repo_type: str | None, message: str | None):
        url = (
            f"https://huggingface.co/{'' if (repo_type or 'model') == 'model' else repo_type + 's/'}{repo_id}"
        )
        return SimpleNamespace(repo_url=RepoUrl(url), commit_url=url, oid="0" * 40, commit_message=message)

    def create_repo(self, repo_id, *, private=None, repo_type=None, exist_ok=False, **kw):
        _repo_dir(root, repo_id, repo_type).mkdir(parents=True, exist_ok=True)
        _log(root, call="create_repo", repo_id=repo_id, repo_type=repo_type or "model", private=private)
        prefix = "" if (repo_type or "model") == "model" else f"{repo_type}s/"
        return RepoUrl(f"https://huggingface.co/{prefix}{repo_id}")

    def upload_folder(self, *, repo_id, folder_path, repo_type=None, allow_patterns=None,
                      ignore_patterns=None, commit_message=None, **kw):  # fmt: skip
        folder, dest = Path(folder_path), _repo_dir(root, repo_id, repo_type)
        paths = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
        kept = list(
            filter_repo_objects(paths, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns)
        )
        for rel in kept:
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(folder / rel, dest / rel)
        _log(root, call="upload_folder", repo_id=repo_id, repo_type=repo_type or "model", files=kept,
             message=commit_message)  # fmt: skip
        return commit(repo_id, repo_type, commit_message)

    def upload_file(
        self, *, path_or_fileobj, path_in_repo, repo_id, repo_type=None, commit_message=None, **kw
    ):
        dest = _repo_dir(root, repo_id, repo_type) / path_in_repo
        dest.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(path_or_fileobj, str | Path):
            shutil.copy2(path_or_fileobj, dest)
        else:
            dest.write_bytes(
                path_or_fileobj if isinstance(path_or_fileobj, bytes) else path_or_fileobj.read()
            )
        _log(root, call="upload_file", repo_id=repo_id, repo_type=repo_type or "model", file=path_in_repo)
        return commit(repo_id, repo_type, commit_message).commit_url

    def ref_call(name):
        def call(self, repo_id, *args, **kw):
            _log(root, call=name, repo_id=repo_id, **{k: v for k, v in kw.items() if k in ("tag", "branch")})

        return call

    def validate(self, repo_type=None):
        # The Hub checks a card's YAML header over HTTP; here: it must parse, and be a mapping.
        import yaml

        header = str(self).split("---")[1]
        assert isinstance(yaml.safe_load(header), dict), "card metadata is not a YAML mapping"
        _log(root, call="validate_card", repo_type=repo_type)

    huggingface_hub.repocard.RepoCard.validate = validate
    HfApi.create_repo = create_repo
    HfApi.upload_folder = upload_folder
    HfApi.upload_file = upload_file
    for name in ("create_tag", "delete_tag", "create_branch"):
        setattr(HfApi, name, ref_call(name))
    # huggingface_hub binds module-level helpers to one HfApi instance at import: rebind the one cards use.
    huggingface_hub.repocard.upload_file = lambda **kw: upload_file(None, **kw)


def calls(root: str | Path) -> list[dict]:
    path = Path(root) / "calls.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def populate_cache(captured_repo: str | Path, cache_dir: str | Path, repo_id: str) -> Path:
    """Write a captured model repo into ``cache_dir`` as huggingface_hub's cache holds a download.

    Blobs named by content hash, a snapshot folder of relative symlinks for one commit, ``refs/main``.
    Returns the snapshot folder.
    """
    captured, repo = Path(captured_repo), Path(cache_dir) / f"models--{repo_id.replace('/', '--')}"
    commit_hash = hashlib.sha1(repo_id.encode()).hexdigest()
    snapshot = repo / "snapshots" / commit_hash
    for src in sorted(p for p in captured.rglob("*") if p.is_file()):
        data = src.read_bytes()
        blob = repo / "blobs" / hashlib.sha256(data).hexdigest()
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes(data)
        link = snapshot / src.relative_to(captured)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(blob, link.parent))
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / "main").write_text(commit_hash)
    return snapshot


if __name__ == "__main__":
    capture_root, module, *argv = sys.argv[1:]
    install(capture_root)
    sys.argv = [module, *argv]
    if module.endswith(".py"):
        runpy.run_path(module, run_name="__main__")
    else:
        runpy.run_module(module, run_name="__main__")
