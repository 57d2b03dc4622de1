#!/usr/bin/env python3
"""Run the vcan suite (or any command) on a real SocketCAN ``vcan0``, inside a small QEMU
virtual machine when this host's kernel has no CAN.

    python3 ci/vcan/vm.py [--timeout S] [-- COMMAND...]

Without a command it runs the vcan suite, ``python -m pytest tests/vcan``. On a host whose
kernel has CAN, the command runs here, on ``vcan0`` (created with modprobe and ip if it is
missing and this is root). Otherwise it runs in a VM: as root, in this repository, in the
host's own root file system (mounted read-only over virtio-9p, TMPDIR a tmpfs on /dev/shm), with
``vcan0`` up and a writable share for results. Its output is printed as it comes and its
exit status is this script's; a VM that fails to boot, or hangs, is exit status 3 within
``--timeout``. Either way ``HIL_VCAN_REQUIRED`` is set, so the suite fails without vcan0.
Needs the Debian packages in PACKAGES (qemu-system-x86, linux-image-amd64, busybox-static,
can-utils, ...), installed here if missing.

Two things make the VM usable. Under TCG the emulated CPU must be ``-cpu max``: numpy's
wheels need x86-64-v2 (SSE4.2, POPCNT), and the default qemu64 CPU dies with SIGILL. And
Python runs ~20-50× slower in the VM, so numba must not compile there (a warm-up that
takes 0.6 s on the host compiles for 8 minutes in the VM): the host compiles first with
a CPU name and feature list both sides share (numba keys its cache on them), and the VM
gets a writable copy of that cache (hil.jit does not use a cache folder it cannot write to).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import TextIO

REPO = Path(__file__).resolve().parents[2]
WORK = REPO / ".cache" / "vm"
# tool -> Debian package. ip: vcan0, and the bus_off fault; modprobe: vcan on a host with CAN;
# pgrep: tests/ci/test_vm.py.
HOST_PACKAGES = {"candump": "can-utils", "ip": "iproute2", "modprobe": "kmod", "pgrep": "procps"}
PACKAGES = {"qemu-system-x86_64": "qemu-system-x86", "busybox": "busybox-static", **HOST_PACKAGES}
MODULE_SUFFIXES = (".ko", ".ko.xz")  # what initramfs.py can unpack
SUITE = ["python", "-m", "pytest", "-p", "no:cacheprovider", "-q", "--durations=0", "tests/vcan"]
NUMBA_ENV = {
    "NUMBA_CPU_NAME": "generic",
    "NUMBA_CPU_FEATURES": "+sse2,+sse3,+ssse3,+sse4.1,+sse4.2,+popcnt,+cx16",
}


def kernel_version() -> str | None:
    """The newest installed kernel that ships vcan as a module."""

    def numeric(version: str) -> list[int]:
        return [int(part) for part in re.findall(r"\d+", version)]

    versions = sorted((k.name.removeprefix("vmlinuz-") for k in Path("/boot").glob("vmlinuz-*")), key=numeric)
    for version in reversed(versions):
        can = Path("/lib/modules") / version / "kernel/drivers/net/can"
        if any((can / f"vcan{suffix}").exists() for suffix in MODULE_SUFFIXES):
            return version
    return None


def ensure_packages(for_vm: bool) -> None:
    """The Debian packages the VM needs (on a host with vcan0, only HOST_PACKAGES)."""
    wanted = PACKAGES if for_vm else HOST_PACKAGES
    missing = [pkg for tool, pkg in wanted.items() if shutil.which(tool) is None]
    if for_vm and kernel_version() is None:
        missing.append("linux-image-amd64")
    if not missing:
        return
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise SystemExit(
            f"vm: missing {' '.join(missing)}: run as root, or: sudo apt-get install {' '.join(missing)}"
        )
    print(f"vm: installing {' '.join(missing)}", file=sys.stderr)
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for step in (
        ["apt-get", "update", "-qq"],
        ["apt-get", "install", "-y", "-qq", "--no-install-recommends", *missing],
    ):
        if subprocess.run(step, env=env).returncode != 0:
            raise SystemExit(f"vm: {' '.join(step[:2])} failed (its output is above)")


def host_vcan0() -> bool:
    """Whether this host has a vcan0 that is up, making it (or bringing it up) when the
    kernel has CAN and this is root."""
    vcan0 = Path("/sys/class/net/vcan0")
    if vcan0.exists() and (vcan0 / "operstate").read_text().strip() != "down":
        return True  # vcan reports "unknown" when up
    if os.geteuid() != 0:
        return False
    steps = (
        []
        if vcan0.exists()
        else [["modprobe", "vcan"], ["ip", "link", "add", "dev", "vcan0", "type", "vcan"]]
    )
    for step in [*steps, ["ip", "link", "set", "up", "vcan0"]]:
        try:
            if subprocess.run(step, capture_output=True).returncode != 0:
                return False
        except OSError:  # no modprobe or ip here: no way to make it
            return False
    return vcan0.exists()


def boot(
    version: str,
    initrd: Path,
    results: Path,
    timeout_s: float,
    console: Path = WORK / "console.txt",
    echo: TextIO | None = None,
) -> tuple[int | None, float]:
    """Boot the VM on ``initrd`` with ``results`` shared writable, and wait for it to power off:
    the exit status its /init wrote for ``results``/run.sh (None if it wrote none: it did not
    boot, or it hung and was killed at ``timeout_s``) and the seconds it ran. ``echo`` gets
    run.sh's output as it comes (the share is the host's folder)."""
    qemu = [
        "qemu-system-x86_64",
        "-accel",
        "tcg",
        "-cpu",
        "max",
        "-m",
        "2048",
        "-smp",
        "2",
        "-nographic",
        "-nic",
        "none",
        "-no-reboot",
        "-kernel",
        f"/boot/vmlinuz-{version}",
        "-initrd",
        str(initrd),
        "-append",
        "console=ttyS0 quiet panic=-1",
        "-virtfs",
        "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
        "-virtfs",
        f"local,path={results},mount_tag=results,security_model=none",
    ]
    output, shown = results / "run.out", 0

    def show_new() -> None:
        nonlocal shown
        if echo is not None and output.exists():
            with open(output, "rb") as f:
                f.seek(shown)
                new = f.read()
            shown += len(new)
            echo.write(new.decode(errors="replace"))
            echo.flush()

    started = time.monotonic()
    console.parent.mkdir(parents=True, exist_ok=True)
    with open(console, "wb") as out:
        vm = subprocess.Popen(qemu, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
        try:
            while vm.poll() is None and time.monotonic() - started < timeout_s:
                time.sleep(1.0)
                show_new()
        finally:
            if vm.poll() is None:  # hung (or we were interrupted): never leave it running
                vm.kill()
                vm.wait()
    show_new()
    took = time.monotonic() - started
    rc_file = results / "run.rc"
    rc = int(rc_file.read_text().strip() or 3) if rc_file.exists() else None
    return rc, took


def host_step(cmd: list[str], what: str, env: dict[str, str] | None = None) -> str:
    """One step of setting up on the host; its output, or exit with one line saying which failed."""
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.stderr.write(done.stdout + done.stderr)
        raise SystemExit(
            f"vm: {what} failed on the host (exit status {done.returncode}; its output is above)"
        )
    return done.stdout


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--timeout", type=float, default=1200.0, help="seconds before the VM counts as hung")
    p.add_argument(
        "--numba-env",
        action="store_true",
        help="print the CPU description numba compiles for here, as shell exports, and exit "
        "(.ci/run gives it to the host suite too, which then loads what was compiled for the VM)",
    )
    p.add_argument("command", nargs=argparse.REMAINDER)
    args = p.parse_args(argv)
    if args.numba_env:
        print("".join(f"export {k}={shlex.quote(v)}\n" for k, v in NUMBA_ENV.items()), end="")
        return 0
    command = (args.command[1:] if args.command[:1] == ["--"] else args.command) or SUITE
    if host_vcan0():  # a kernel with CAN: no VM needed
        print("vm: this host has vcan0; running here", file=sys.stderr)
        ensure_packages(for_vm=False)
        python = REPO / ".venv" / "bin"
        env = {**os.environ, "PATH": f"{python}:{os.environ.get('PATH', '')}", "HIL_VCAN_REQUIRED": "1"}
        try:
            return subprocess.run(command, cwd=REPO, env=env, timeout=args.timeout).returncode
        except subprocess.TimeoutExpired:  # subprocess.run has killed it
            print(f"vm: no result within {args.timeout:.0f} s", file=sys.stderr)
            return 3
    ensure_packages(for_vm=True)
    version = kernel_version()
    if version is None:
        raise SystemExit("vm: no kernel with vcan.ko in /boot and /lib/modules")
    results = WORK / "results"
    shutil.rmtree(results, ignore_errors=True)
    results.mkdir(parents=True)
    initrd = WORK / "initramfs.cpio.gz"
    host_step(
        [sys.executable, str(REPO / "ci/vcan/initramfs.py"), str(initrd), version, str(results)],
        "building the initramfs",
    )
    python = REPO / ".venv" / "bin" / "python"
    env = {**os.environ, **NUMBA_ENV}
    # Compile (or load) on the host what the VM will run: the estimator's and the codec's
    # kernels, then the emulator's (a short demo).
    warm = (
        "from hil.icd.profile import icd_codec; from estimator.core import Estimator; from hil.config.filter import "
        "load_filter; from estimator.node import EstimatorNode; EstimatorNode(icd_codec(), Estimator(load_filter())).warm_up()"
    )
    host_step([str(python), "-c", warm], "compiling the estimator", env)
    host_step(
        [str(python), "-m", "hil", "demo", "-d", "5", "--no-rerun", "--json", "-o", str(WORK / "warm-demo")],
        "compiling the emulator (a 5 s demo)",
        env,
    )
    # The user's cache folder (hil/jit.py), or NUMBA_CACHE_DIR if set.
    cache = host_step(
        [str(python), "-c", "import os, hil.jit; print(os.environ['NUMBA_CACHE_DIR'])"],
        "finding numba's cache",
        env,
    ).strip()
    if not Path(cache).is_dir() or not any(Path(cache).iterdir()):  # hil.jit found it unusable, and said why
        raise SystemExit(
            f"vm: numba's cache {cache} is empty after compiling on the host, so the VM would compile "
            "for longer than its timeout (`python3 dev.py demo -d 5 --no-rerun` says why)"
        )
    q = shlex.quote
    # The VM's scratch is a tmpfs on /dev/shm (the host's root, /tmp included, is read-only
    # there). Setting up is all-or-nothing (set -e): a cache not copied would have numba
    # compile in the VM, for longer than the timeout.
    scratch = "/dev/shm/hil"
    variables = {
        "NUMBA_CACHE_DIR": f"{scratch}/numba-cache",
        **NUMBA_ENV,
        "TMPDIR": scratch,
        "HOME": f"{scratch}/home",
        "HIL_VCAN_ARTIFACTS": str(results / "artifacts"),
        "HIL_VCAN_REQUIRED": "1",
    }
    (results / "run.sh").write_text(
        f"set -e\nmkdir -p {scratch}/home\ncd {q(str(REPO))}\ncp -r {q(cache)} {scratch}/numba-cache\n"
        + "".join(f"export {k}={q(v)}\n" for k, v in variables.items())
        + f"export PATH={q(str(python.parent))}:$PATH\nset +e\n{shlex.join(command)}\n"
    )
    rc, took = boot(version, initrd, results, args.timeout, echo=sys.stdout)
    if rc is not None:
        print(f"vm: the command ran in the VM; the VM took {took:.0f} s", file=sys.stderr)
        return rc
    if took >= args.timeout:
        print(f"vm: no result within {args.timeout:.0f} s (console: {WORK / 'console.txt'})", file=sys.stderr)
    else:
        print(
            f"vm: the VM stopped without a result after {took:.0f} s (console: {WORK / 'console.txt'})",
            file=sys.stderr,
        )
    return 3


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
