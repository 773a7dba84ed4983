"""Network namespaces for multi-host tests: one namespace per host, veth pairs to a hub, tc netem.

Needs root (CAP_NET_ADMIN + CAP_SYS_ADMIN) and iproute2. Everything created carries a unique
prefix and is removed by ``Topology.close()`` (also on failure, also processes started in it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def can_create_namespaces() -> str | None:
    """None if namespaces can be created here, else the reason."""
    if subprocess.run(["which", "ip"], capture_output=True).returncode != 0:
        return "iproute2 (ip) not installed"
    if subprocess.run(["which", "tc"], capture_output=True).returncode != 0:
        return "tc (iproute2) not installed"
    name = f"rspuprobe{os.getpid()}"
    r = _ip("netns", "add", name, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


def netem_available() -> bool:
    """Does this kernel have sch_netem? (Some VM kernels are built without it.)"""
    name = f"rspuprobe{os.getpid()}n"
    if _ip("netns", "add", name, check=False).returncode != 0:
        return False
    try:
        _ip("-n", name, "link", "add", "pa", "type", "veth", "peer", "name", "pb", check=False)
        r = subprocess.run(["tc", "-n", name, "qdisc", "add", "dev", "pa", "root", "netem",
                            "delay", "1ms"], capture_output=True, text=True, timeout=10)
        return r.returncode == 0
    finally:
        _ip("netns", "del", name, check=False)


class Topology:
    """A hub namespace and spokes; spoke i reaches the hub at 10.<k>.<i>.1, the hub it at .2.

    Links named in ``impaired`` can be impaired (``netem``): with ``tc netem`` on both veth ends
    when the kernel has sch_netem, else through a userspace TUN wire (tests/helpers/tunwire.py) with the
    same per-packet delay/loss semantics."""

    def __init__(self, hub: str, spokes: list[str], impaired: tuple[str, ...] = ()) -> None:
        self.tag = uuid.uuid4().hex[:5]
        self.k = 200 + int(self.tag, 16) % 50
        self.ns = {n: f"rspu{self.tag}{n[:4]}" for n in [hub, *spokes]}
        self.hub = hub
        self.procs: list[subprocess.Popen] = []
        self.links: dict[str, tuple[str, str]] = {}  # spoke -> (hub-side dev, spoke-side dev)
        self.addr: dict[str, tuple[str, str]] = {}  # spoke -> (hub ip, spoke ip)
        self.use_netem = netem_available() if impaired else True
        self.wires: dict[str, tuple[subprocess.Popen, Path]] = {}
        try:
            for ns in self.ns.values():
                _ip("netns", "add", ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            for i, s in enumerate(spokes, 1):
                h_dev, s_dev = f"h{self.tag}{i}", f"s{self.tag}{i}"
                hip, sip = f"10.{self.k}.{i}.1", f"10.{self.k}.{i}.2"
                if s in impaired and not self.use_netem:
                    self._tun_wire(s, h_dev, s_dev)
                    _ip("-n", self.ns[hub], "addr", "add", hip, "peer", sip, "dev", h_dev)
                    _ip("-n", self.ns[s], "addr", "add", sip, "peer", hip, "dev", s_dev)
                else:
                    _ip("link", "add", h_dev, "netns", self.ns[hub], "type", "veth", "peer",
                        "name", s_dev, "netns", self.ns[s])
                    _ip("-n", self.ns[hub], "addr", "add", f"{hip}/24", "dev", h_dev)
                    _ip("-n", self.ns[s], "addr", "add", f"{sip}/24", "dev", s_dev)
                _ip("-n", self.ns[hub], "link", "set", h_dev, "up")
                _ip("-n", self.ns[s], "link", "set", s_dev, "up")
                self.links[s] = (h_dev, s_dev)
                self.addr[s] = (hip, sip)
        except BaseException:
            self.close()
            raise

    def _tun_wire(self, spoke: str, h_dev: str, s_dev: str) -> None:
        control = Path(tempfile.mkdtemp(prefix="rspu-wire-")) / "control.json"
        control.write_text("{}")
        p = subprocess.Popen([sys.executable, str(HERE / "tunwire.py"), self.ns[self.hub], h_dev,
                              self.ns[spoke], s_dev, str(control)], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, start_new_session=True, text=True)
        self.procs.append(p)
        line = p.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"tun wire did not start: {line}{p.stdout.read()}")
        self.wires[spoke] = (p, control)

    @property
    def impairment(self) -> str:
        return "tc netem" if self.use_netem else "userspace TUN wire (kernel without sch_netem)"

    # ---------------------------------------------------------------- processes
    def popen(self, host: str, argv: list[str], log: Path, env: dict | None = None,
              cwd: str | None = None) -> subprocess.Popen:
        p = subprocess.Popen(["ip", "netns", "exec", self.ns[host], *argv], stdout=open(log, "wb"),
                             stderr=subprocess.STDOUT, env=env, cwd=cwd, start_new_session=True)
        self.procs.append(p)
        return p

    def run(self, host: str, argv: list[str], timeout: float = 10) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.ns[host], *argv], capture_output=True,
                              text=True, timeout=timeout)

    @staticmethod
    def stop(p: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10) -> None:
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)  # the process group it leads (daemon + its worker)
            except ProcessLookupError:
                return
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)

    # ---------------------------------------------------------------- link impairment
    def netem(self, spoke: str, spec: str | None) -> None:
        """Apply ``tc netem`` ``spec`` (e.g. "delay 50ms loss 5%") to both ends of the spoke's
        link (each direction gets it once); None removes it."""
        if spoke in self.wires:
            d: dict = {}
            for k, v in zip(spec.split()[::2], spec.split()[1::2]) if spec else ():
                if k == "delay":
                    d["delay_ms"] = float(v.removesuffix("ms"))
                elif k == "loss":
                    d["loss"] = float(v.removesuffix("%")) / 100
                else:
                    raise ValueError(f"tun wire: unsupported netem option {k}")
            ctl = self.wires[spoke][1]
            tmp = ctl.with_suffix(".tmp")
            tmp.write_text(json.dumps(d))
            os.replace(tmp, ctl)
            time.sleep(0.12)  # the wire re-reads its control file every 50 ms
            return
        h_dev, s_dev = self.links[spoke]
        for ns, dev in ((self.ns[self.hub], h_dev), (self.ns[spoke], s_dev)):
            subprocess.run(["tc", "-n", ns, "qdisc", "del", "dev", dev, "root"], capture_output=True)
            if spec:
                subprocess.run(["tc", "-n", ns, "qdisc", "add", "dev", dev, "root", "netem",
                                *spec.split()], check=True, capture_output=True, timeout=10)

    def close(self) -> None:
        for p in reversed(self.procs):  # SIGTERM first: daemons clean up their shared memory
            try:
                self.stop(p, signal.SIGTERM, timeout=8)
            except Exception:  # noqa: BLE001 - cleanup goes on
                pass
        for ns in self.ns.values():
            _ip("netns", "pids", ns, check=False)
            _ip("netns", "del", ns, check=False)

    def __enter__(self) -> "Topology":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
