"""The vcan suite's VM (ci/vcan/vm.py) fails clearly and in bounded time: a command's exit
status comes out as it is, a VM that cannot boot stops at once, one that hangs is killed at
its timeout. Needs qemu, busybox and a kernel with vcan.ko here (``make test-vcan``
installs them); without them these are skipped."""

import gzip
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import REPO

CI = REPO / "ci" / "vcan"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"ci_vcan_{name}", CI / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


vm, initramfs = load("vm"), load("initramfs")
KERNEL = vm.kernel_version()
pytestmark = pytest.mark.skipif(
    KERNEL is None or not all(shutil.which(t) for t in ("qemu-system-x86_64", "busybox")),
    reason="needs qemu-system-x86, busybox-static and linux-image-amd64: make test-vcan installs them",
)


def booted_with(tmp_path: Path, script: str, timeout_s: float) -> tuple[int | None, float]:
    """The VM on a real initramfs, running ``script`` as its run.sh."""
    results = tmp_path / "results"
    results.mkdir()
    initrd = tmp_path / "initramfs.cpio.gz"
    initramfs.build(initrd, KERNEL, str(results))
    (results / "run.sh").write_text(script)
    return vm.boot(KERNEL, initrd, results, timeout_s, console=tmp_path / "console.txt")


def qemu_running_on(initrd: Path) -> bool:
    return subprocess.run(["pgrep", "-f", str(initrd)], capture_output=True).returncode == 0


def test_the_command_s_exit_status_is_the_vm_s_result(tmp_path):
    rc, _ = booted_with(tmp_path, "ls /sys/class/net/vcan0 > /dev/null && exit 7\n", timeout_s=300)
    assert rc == 7  # vcan0 was there, and the status came back as it was


def test_a_vm_that_hangs_is_killed_at_its_timeout(tmp_path):
    rc, took = booted_with(tmp_path, "sleep 600\n", timeout_s=15)
    assert rc is None and 15 <= took < 25
    assert not qemu_running_on(tmp_path / "initramfs.cpio.gz")


def test_a_vm_that_cannot_boot_stops_at_once(tmp_path):
    """A kernel with no usable initramfs panics; panic=-1 and -no-reboot make that qemu's exit."""
    initrd = tmp_path / "broken.cpio.gz"
    initrd.write_bytes(gzip.compress(b"not a cpio archive"))
    (tmp_path / "results").mkdir()
    rc, took = vm.boot(KERNEL, initrd, tmp_path / "results", 300, console=tmp_path / "console.txt")
    assert rc is None and took < 120
    assert "panic" in (tmp_path / "console.txt").read_text(errors="replace").lower()


def test_on_a_kernel_with_can_the_command_runs_right_there_on_a_vcan0_it_makes(tmp_path):
    """vm.py on a host whose kernel has CAN (the VM's own): no VM, and vcan0 made when
    missing."""
    repo = CI.parents[1]
    inner = "test -e /sys/class/net/vcan0 && exit 7"
    script = f"ip link del vcan0 && cd {repo} && {sys.executable} ci/vcan/vm.py -- sh -c '{inner}' 2> {tmp_path}/results/said\n"
    rc, _ = booted_with(tmp_path, script, timeout_s=300)
    assert rc == 7, (tmp_path / "results" / "said").read_text()
    assert "this host has vcan0; running here" in (tmp_path / "results" / "said").read_text()
