"""A private, throw-away podman set-up for building and running the icpg image on this machine.

Nothing global changes: podman reads its storage and engine settings from files in a temporary
directory (`CONTAINERS_STORAGE_CONF`, `CONTAINERS_CONF`), keeps its images and containers there,
and everything it starts or creates is recorded by id and removed by id on `close()`, after
which the directory itself is deleted. The settings are the four found necessary on
machines like this project's dev and CI machines:

- storage driver `overlay` (vfs works but grows to gigabytes), graphroot/runroot in the temp dir;
- OCI runtime `runc` (crun fails on the hybrid cgroup layout here);
- default ulimits `nofile=20000:20000`, `nproc=32768:32768` (higher ones are refused);
- `netns = "host"` (a bridge network would leave interfaces and iptables rules behind).

Used by `tests/test_container.py` and by `scripts/container_smoke.py`. Needs root and
`apt-get install podman runc debootstrap`.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Sequence

STORAGE_CONF = """\
[storage]
driver = "overlay"
graphroot = "{root}/storage"
runroot = "{root}/run"

[storage.options.overlay]
mountopt = "nodev"
"""

CONTAINERS_CONF = """\
[containers]
netns = "host"
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]
log_driver = "k8s-file"

[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
tmp_dir = "{root}/libpod-tmp"
volume_path = "{root}/volumes"
static_dir = "{root}/storage/libpod"
"""


class PodmanError(RuntimeError):
    """A podman command failed; the message carries the command and its stderr tail."""


def podman_missing() -> str | None:
    """Return why podman cannot be used here (a one-line reason), or None if it can."""
    for tool in ("podman", "runc"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt-get install podman runc debootstrap)"
    if os.geteuid() != 0:
        return "the podman sandbox needs root (rootless podman is not set up on these machines)"
    return None


class PodmanSandbox:
    """Private podman storage + config in a temp dir; tracks and removes what it creates.

    Use as a context manager::

        with PodmanSandbox() as pm:
            image_id = pm.build(context, tag="localhost/icpg:test", build_args={...})
            cid = pm.run_detached(image_id, ["icpg", "serve"])
    """

    def __init__(self, parent: str | os.PathLike[str] | None = None, log=print) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="icpg-podman-", dir=parent))
        self.log = log
        self.containers: list[str] = []   # ids, in creation order
        self.images: list[str] = []       # ids, in creation order
        (self.root / "storage").mkdir()
        (self.root / "run").mkdir()
        (self.root / "libpod-tmp").mkdir()
        (self.root / "volumes").mkdir()
        storage_conf = self.root / "storage.conf"
        containers_conf = self.root / "containers.conf"
        storage_conf.write_text(STORAGE_CONF.format(root=self.root))
        containers_conf.write_text(CONTAINERS_CONF.format(root=self.root))
        self.env = dict(os.environ)
        self.env["CONTAINERS_STORAGE_CONF"] = str(storage_conf)
        self.env["CONTAINERS_CONF"] = str(containers_conf)
        self.env["TMPDIR"] = str(self.root / "libpod-tmp")   # build contexts, image blobs
        self.env.pop("DOCKER_HOST", None)
        self._closed = False

    # -- plumbing -------------------------------------------------------------------------
    def podman(self, *args: str, timeout: float = 600, check: bool = True,
               input_bytes: bytes | None = None, stream: bool = False) -> subprocess.CompletedProcess:
        """Run `podman ARGS...` in the sandbox; stdout/stderr captured (or streamed to ours)."""
        cmd = ["podman", *args]
        proc = subprocess.run(
            cmd, env=self.env, input=input_bytes, timeout=timeout,
            stdout=None if stream else subprocess.PIPE,
            stderr=None if stream else subprocess.PIPE,
        )
        if check and proc.returncode != 0:
            tail = (proc.stderr or b"").decode(errors="replace")[-3000:]
            raise PodmanError(f"{' '.join(cmd[:6])}... exited {proc.returncode}: {tail}")
        return proc

    def out(self, *args: str, timeout: float = 600) -> str:
        """stdout of `podman ARGS...`, stripped."""
        return self.podman(*args, timeout=timeout).stdout.decode().strip()

    # -- things that create objects (recorded for cleanup) --------------------------------
    def import_rootfs(self, rootfs: Path, tag: str) -> str:
        """`tar -C rootfs -c . | podman import - TAG`; returns the image id."""
        tar = subprocess.Popen(["tar", "-C", str(rootfs), "--numeric-owner", "-c", "."],
                               stdout=subprocess.PIPE)
        proc = subprocess.run(["podman", "import", "-", tag], env=self.env, stdin=tar.stdout,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=600)
        tar.stdout.close()
        if tar.wait() != 0 or proc.returncode != 0:
            raise PodmanError(f"podman import failed: {proc.stderr.decode(errors='replace')[-2000:]}")
        image_id = self.image_id(tag)
        self.images.append(image_id)
        return image_id

    def load(self, archive: Path) -> str:
        """`podman load -i ARCHIVE`; returns the id of the (single) image it holds."""
        out = self.out("load", "-q", "-i", str(archive))
        # "Loaded image: docker.io/library/python:3.11-slim" (or "Loaded image(s): ...")
        ref = out.splitlines()[-1].split(":", 1)[1].strip().split(",")[0].strip()
        image_id = self.image_id(ref)
        self.images.append(image_id)
        return image_id

    def build(self, context: Path, *, tag: str, containerfile: Path | None = None,
              build_args: dict[str, str] | None = None, network: str = "host",
              timeout: float = 900) -> str:
        """`podman build --pull=never` of CONTEXT (docker format, so HEALTHCHECK is kept).

        NETWORK is "host" (the notes' setting) or "none" (proves a build needs no network).
        Returns the image id.
        """
        args = ["build", "--pull=never", "--format", "docker", "--network", network,
                "--layers=false", "--rm", "--force-rm", "-t", tag]
        if containerfile is not None:
            args += ["-f", str(containerfile)]
        for key, value in (build_args or {}).items():
            args += ["--build-arg", f"{key}={value}"]
        args.append(str(context))
        try:
            self.podman(*args, timeout=timeout, stream=True)
        finally:
            self._record_new_images()   # intermediate stages too, even when the build failed
        return self.image_id(tag)

    def run_detached(self, image: str, command: Sequence[str] = (), *,
                     options: Sequence[str] = ()) -> str:
        """`podman run -d OPTIONS IMAGE COMMAND`; returns the container id."""
        cid = self.out("run", "-d", *options, image, *command)
        self.containers.append(cid)
        return cid

    # -- queries ---------------------------------------------------------------------------
    def image_id(self, ref: str) -> str:
        return self.out("image", "inspect", "--format", "{{.Id}}", ref)

    def _record_new_images(self) -> None:
        ids = self.podman("images", "-a", "-q", "--no-trunc", check=False).stdout.decode().split()
        for image_id in ids:
            image_id = image_id.removeprefix("sha256:")
            if image_id not in self.images:
                self.images.append(image_id)

    def save(self, ref: str, archive: Path) -> None:
        """`podman save` REF to ARCHIVE atomically (written beside it, then renamed)."""
        partial = archive.with_name(archive.name + ".partial")
        partial.unlink(missing_ok=True)
        self.out("save", "-q", "--format", "docker-archive", "-o", str(partial), ref)
        partial.rename(archive)

    # -- cleanup ---------------------------------------------------------------------------
    def close(self) -> list[str]:
        """Remove every container and image this sandbox made, by id, then the temp dir.

        Returns a list of problems (empty when everything went); never raises.
        """
        if self._closed:
            return []
        self._closed = True
        problems: list[str] = []
        # buildah working containers of a failed build are not in self.containers: find them
        external = self.podman("ps", "-a", "-q", "--no-trunc", "--external", check=False)
        for cid in external.stdout.decode().split():
            if cid not in self.containers:
                self.containers.append(cid)
        for cid in reversed(self.containers):
            rm = self.podman("rm", "-f", "-t", "5", cid, check=False, timeout=120)
            if rm.returncode != 0 and b"no such container" not in rm.stderr.lower():
                problems.append(f"podman rm {cid[:12]}: {rm.stderr.decode(errors='replace').strip()}")
        self._record_new_images()
        for image_id in reversed(self.images):
            rmi = self.podman("rmi", "-f", image_id, check=False, timeout=120)
            err = rmi.stderr.decode(errors="replace").lower()
            if rmi.returncode != 0 and "image not known" not in err and "no such image" not in err:
                problems.append(f"podman rmi {image_id[:12]}: {err.strip()}")
        left = self.podman("ps", "-a", "-q", "--external", check=False).stdout.decode().split()
        left_images = self.podman("images", "-a", "-q", check=False).stdout.decode().split()
        if left or left_images:
            problems.append(f"left behind: containers {left}, images {left_images}")
        # the overlay driver bind-mounts its home onto itself; let go of that before deleting
        for mount_point in self._mounts_under_root():
            subprocess.run(["umount", "-l", mount_point], check=False)
        for attempt in range(5):
            try:
                shutil.rmtree(self.root)
                break
            except OSError as exc:
                if attempt == 4:
                    problems.append(f"could not remove {self.root}: {exc}")
                time.sleep(1)
        if self._mounts_under_root():
            problems.append(f"mounts left under {self.root}: {self._mounts_under_root()}")
        leftover = self.processes_using_root()
        if leftover:
            problems.append(f"processes still running from the sandbox: {leftover}")
        return problems

    def processes_using_root(self) -> list[str]:
        """'PID command' of each process whose command line names the sandbox dir (conmon...)."""
        needle = str(self.root).encode()
        found = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if needle in cmdline:
                program = cmdline.split(b"\0")[0].decode(errors="replace")
                found.append(f"{entry.name} {program}")
        return found

    def _mounts_under_root(self) -> list[str]:
        root = str(self.root)
        points = []
        with open("/proc/self/mountinfo") as mountinfo:
            for line in mountinfo:
                point = line.split()[4]
                if point == root or point.startswith(root + "/"):
                    points.append(point)
        return sorted(points, key=len, reverse=True)   # deepest first

    def __enter__(self) -> "PodmanSandbox":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for problem in self.close():
            self.log(f"podman cleanup: {problem}")
