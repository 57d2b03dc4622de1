#!/usr/bin/env python3
"""Build the vcan VM's initramfs from Debian's packages already installed on this host.

Contents: busybox (static) as the whole userland, the kernel modules that SocketCAN's
vcan and a virtio-9p share of the host's root need (with their dependencies, in load
order, from the kernel's modules.dep), and an ``/init`` that loads them, creates
``vcan0``, mounts the host's root read-only and a writable results folder over it,
chroots into the host's root and runs ``run.sh`` from the results folder, writing its
exit status beside it, then powers off. Scratch space is a tmpfs on /dev/shm: a tmpfs on
/tmp would hide a repository (or a results folder) that lives under the host's /tmp. Nothing binary is kept in the repository.

    python3 ci/vcan/initramfs.py OUT.cpio.gz KERNEL_VERSION RESULTS_DIR
"""

from __future__ import annotations

import gzip
import io
import lzma
import os
import shutil
import stat
import sys
from pathlib import Path

WANTED = ("vcan", "can-raw", "9p", "9pnet_virtio", "virtio_pci")

INIT = """#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules.order); do insmod /modules/$m || echo "init: insmod $m failed"; done
ip link add dev vcan0 type vcan && ip link set up vcan0
mkdir -p /host
mount -t 9p -o trans=virtio,version=9p2000.L,ro hostroot /host || echo "init: no host root"
mount -t proc proc /host/proc
mount -t sysfs sys /host/sys
mount -o bind /dev /host/dev
mkdir -p /host/dev/shm && mount -t tmpfs shm /host/dev/shm
mount -t 9p -o trans=virtio,version=9p2000.L results /host{results} || echo "init: no results share"
echo "init: vcan0 $(cat /sys/class/net/vcan0/operstate 2>/dev/null)"
chroot /host /bin/sh -c 'cd {results} && /bin/sh ./run.sh > ./run.out 2>&1; echo $? > ./run.rc'
sync
poweroff -f
"""


def module_closure(kernel: str) -> list[str]:
    """The wanted modules and their dependencies, each after what it needs."""
    base = Path("/lib/modules") / kernel
    deps: dict[str, list[str]] = {}
    by_name: dict[str, str] = {}
    for line in (base / "modules.dep").read_text().splitlines():
        path, _, rest = line.partition(":")
        deps[path] = rest.split()
        name = Path(path).name.split(".ko")[0]
        by_name[name] = by_name[name.replace("_", "-")] = path
    order: list[str] = []

    def visit(path: str) -> None:
        if path in order:
            return
        for d in deps.get(path, []):
            visit(d)
        order.append(path)

    for name in WANTED:
        visit(by_name[name])
    return order


class Cpio:
    """A newc cpio archive, the format the kernel unpacks an initramfs from."""

    def __init__(self) -> None:
        self.buf = io.BytesIO()
        self.ino = 1

    def add(self, name: str, data: bytes = b"", mode: int = 0o100644) -> None:
        fields = [self.ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(name) + 1, 0]
        self.ino += 1
        header = b"070701" + b"".join(b"%08X" % f for f in fields)
        self.buf.write(header + name.encode() + b"\0")
        self.buf.write(b"\0" * (-(len(header) + len(name) + 1) % 4))
        self.buf.write(data)
        self.buf.write(b"\0" * (-len(data) % 4))

    def dir(self, name: str) -> None:
        self.add(name, mode=stat.S_IFDIR | 0o755)

    def finish(self) -> bytes:
        self.add("TRAILER!!!", mode=0)
        return self.buf.getvalue()


def build(out: Path, kernel: str, results: str) -> None:
    busybox = shutil.which("busybox")
    if busybox is None:
        raise SystemExit("initramfs: busybox not found (apt-get install busybox-static)")
    archive = Cpio()
    for d in ("bin", "dev", "proc", "sys", "host", "modules"):
        archive.dir(d)
    archive.add("bin/busybox", Path(busybox).read_bytes(), 0o100755)
    order = module_closure(kernel)
    for path in order:
        data = (Path("/lib/modules") / kernel / path).read_bytes()
        if path.endswith(".xz"):
            data = lzma.decompress(data)
        archive.add(f"modules/{Path(path).name.removesuffix('.xz')}", data)
    archive.add("modules.order", "\n".join(Path(p).name.removesuffix(".xz") for p in order).encode() + b"\n")
    archive.add("init", INIT.replace("{results}", results).encode(), 0o100755)
    out.write_bytes(gzip.compress(archive.finish(), 6))


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    build(Path(sys.argv[1]), sys.argv[2], os.path.abspath(sys.argv[3]))
