"""Make the images the icpg Dockerfile needs on a machine that cannot reach an image registry.

`FROM python:3.11-slim` cannot be pulled here, so a LOCAL STAND-IN is made and tagged
`docker.io/library/python:3.11-slim` inside a private podman store (see podman_sandbox.py):

1. `debootstrap --variant=minbase bookworm ROOTFS MIRROR`, with the Debian mirror that
   /etc/apt/sources.list* already names;
2. `tar -C ROOTFS -c . | podman import - docker.io/library/debian:bookworm`;
3. `podman build` of scripts/standin/Containerfile (Debian's python3 3.11, python3-venv,
   python3-pip) FROM that, tagged docker.io/library/python:3.11-slim and labelled
   `org.icpg.base-standin=true`.

The result is cached as a `podman save` archive, keyed by a hash of everything that went into
it (the Containerfile, the suite, the mirror) and at most CACHE_MAX_AGE_S old, so CI on the
same machine skips the ~1-2 minutes of steps 1-3. An archive that fails to load, or loads into
an image without the stand-in label or without Python 3.11, is deleted and rebuilt.
"""

from __future__ import annotations

import glob
import hashlib
import os
import re
import subprocess
import time
from pathlib import Path

from podman_sandbox import PodmanError, PodmanSandbox

HERE = Path(__file__).resolve().parent
STANDIN_CONTAINERFILE = HERE / "standin" / "Containerfile"
STANDIN_TAG = "docker.io/library/python:3.11-slim"
DEBIAN_TAG = "docker.io/library/debian:bookworm"
SUITE = "bookworm"
STANDIN_LABEL = "org.icpg.base-standin"
CACHE_MAX_AGE_S = 7 * 24 * 3600   # a week: security fixes in the mirror get picked up


def default_cache_dir() -> Path:
    """Where built base archives and wheelhouses are kept between runs on this machine."""
    base = os.environ.get("ICPG_CONTAINER_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "icpg-container")
    return Path(base)


def debian_mirror() -> str:
    """The first Debian archive URI named in /etc/apt/sources.list* (not the security one)."""
    files = ["/etc/apt/sources.list", *sorted(glob.glob("/etc/apt/sources.list.d/*"))]
    for name in files:
        try:
            text = Path(name).read_text()
        except OSError:
            continue
        # deb822 ("URIs: http://...") and one-line ("deb http://... bookworm main") formats
        uris = re.findall(r"^\s*URIs:\s*(\S+)", text, flags=re.M)
        uris += re.findall(r"^\s*deb\s+(?:\[[^\]]*\]\s+)?(\S+)", text, flags=re.M)
        for uri in uris:
            if "security" not in uri:
                return uri
    raise RuntimeError("no Debian mirror found in /etc/apt/sources.list*; "
                       "debootstrap needs one to make the local base image")


def standin_key(mirror: str) -> str:
    """A hash of every input of the stand-in image (recipe, suite, mirror)."""
    digest = hashlib.sha256()
    digest.update(STANDIN_CONTAINERFILE.read_bytes())
    digest.update(f"{SUITE}|minbase|{mirror}".encode())
    return digest.hexdigest()[:16]


def _is_standin(pm: PodmanSandbox, ref: str) -> bool:
    label = pm.out("image", "inspect", "--format",
                   "{{index .Config.Labels \"" + STANDIN_LABEL + "\"}}", ref)
    if label != "true":
        return False
    version = pm.podman("run", "--rm", ref, "python3", "-c",
                        "import sys, venv, ensurepip; print('%d.%d' % sys.version_info[:2])",
                        check=False, timeout=120)
    return version.returncode == 0 and version.stdout.decode().strip() == "3.11"


def ensure_python_standin(pm: PodmanSandbox, cache_dir: Path | None, log=print) -> str:
    """Make STANDIN_TAG exist in PM's store (from the cache if a valid archive is there).

    Returns the image id. Steps and their seconds are reported through LOG.
    """
    mirror = debian_mirror()
    archive = None
    if cache_dir is not None:
        cache_dir.mkdir(parents=True, exist_ok=True)
        archive = cache_dir / f"python-3.11-slim-standin-{standin_key(mirror)}.tar"
        if archive.exists() and time.time() - archive.stat().st_mtime < CACHE_MAX_AGE_S:
            start = time.monotonic()
            try:
                image_id = pm.load(archive)
                if _is_standin(pm, STANDIN_TAG):
                    log(f"base: loaded the cached local stand-in for {STANDIN_TAG} from "
                        f"{archive} ({time.monotonic() - start:.1f} s)")
                    return image_id
                log(f"base: cached archive {archive} is not a valid stand-in; rebuilding")
            except PodmanError as exc:
                log(f"base: cached archive {archive} did not load ({exc}); rebuilding")
            archive.unlink(missing_ok=True)
        for stale in cache_dir.glob("python-3.11-slim-standin-*.tar*"):
            if stale != archive:
                stale.unlink(missing_ok=True)

    rootfs = pm.root / "rootfs"
    start = time.monotonic()
    log(f"base: debootstrap --variant=minbase {SUITE} from {mirror} ...")
    proc = subprocess.run(["debootstrap", "--variant=minbase", SUITE, str(rootfs), mirror],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(f"debootstrap failed ({proc.returncode}): "
                           f"{proc.stdout.decode(errors='replace')[-3000:]}")
    log(f"base: debootstrap took {time.monotonic() - start:.1f} s")
    # the downloaded .debs and package lists are not part of a slim base
    subprocess.run(["sh", "-c", f"rm -rf {rootfs}/var/cache/apt/archives/*.deb "
                    f"{rootfs}/var/lib/apt/lists/* {rootfs}/var/log/*.log"], check=False)
    start = time.monotonic()
    pm.import_rootfs(rootfs, DEBIAN_TAG)
    subprocess.run(["rm", "-rf", "--one-file-system", str(rootfs)], check=False)
    log(f"base: imported {DEBIAN_TAG} ({time.monotonic() - start:.1f} s)")
    start = time.monotonic()
    image_id = pm.build(STANDIN_CONTAINERFILE.parent, tag=STANDIN_TAG,
                        containerfile=STANDIN_CONTAINERFILE, timeout=900)
    if not _is_standin(pm, STANDIN_TAG):
        raise RuntimeError(f"the stand-in image {STANDIN_TAG} has no Python 3.11 with venv")
    log(f"base: built the local stand-in {STANDIN_TAG} FROM {DEBIAN_TAG} "
        f"({time.monotonic() - start:.1f} s)")
    if archive is not None:
        start = time.monotonic()
        pm.save(STANDIN_TAG, archive)
        log(f"base: cached it as {archive} ({archive.stat().st_size / 2**20:.0f} MiB, "
            f"{time.monotonic() - start:.1f} s)")
    return image_id
