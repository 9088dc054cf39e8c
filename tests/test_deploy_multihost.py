"""Multi-host deployment on loopback: `swarmx router` processes standing for two hosts, agents split between
them, the sim on the "ground station" router; and a TLS router with access control that lets only swarm
members publish on the swarm's keys."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from deploy.router import tls_client_pairs
from transport.config import free_tcp_port, make_config

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "deploy" / "configs" / "lanes4.yaml"


def spawn(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    fh = log.open("wb")
    try:
        return subprocess.Popen(
            [sys.executable, "-m", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,
        )
    finally:
        fh.close()


def wait_for_line(log: Path, text: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(2)


def test_agents_split_between_two_routers(tmp_path: Path) -> None:
    """Host A (ground station: router + sim) and host B (an onboard computer: router + two agents); two more
    agents on A. The run completes with every drone at its goal, the trajectories crossing the routers."""
    pa, pb = free_tcp_port(), free_tcp_port()
    a, b = f"tcp/127.0.0.1:{pa}", f"tcp/127.0.0.1:{pb}"
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(spawn(["coordinator.cli", "router", "--listen", a], tmp_path / "router-a.log"))
        assert wait_for_line(tmp_path / "router-a.log", "listening on", 20)
        procs.append(
            spawn(["coordinator.cli", "router", "--listen", b, "--connect", a], tmp_path / "router-b.log")
        )
        assert wait_for_line(tmp_path / "router-b.log", "listening on", 20)
        out = tmp_path / "results.json"
        sim = spawn(
            ["coordinator.cli", "sim", str(SCENARIO), "--publish-goals", "--out", str(out), "--connect", a],
            tmp_path / "sim.log",
        )
        procs.append(sim)
        for d, ep in (("d1", a), ("d2", a), ("d3", b), ("d4", b)):
            procs.append(
                spawn(
                    ["coordinator.cli", "agent", "--id", d, "--scenario", str(SCENARIO), "--connect", ep],
                    tmp_path / f"agent-{d}.log",
                )
            )
        sim.wait(180)
        assert sim.returncode == 0, (tmp_path / "sim.log").read_text()[-2000:]
        res = json.loads(out.read_text())
        assert res["success"], res["per_drone"]
        assert res["faults"]["deadline_misses"] == 0
        print(
            json.dumps(
                {
                    "multihost_mission_time_s": res["mission_time_s"],
                    "exchange_latency_ms_p50": res.get("exchange_latency_ms", {}).get("p50"),
                }
            )
        )
    finally:
        stop(procs)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed: cannot make test certificates")
    d = tmp_path_factory.mktemp("certs")
    subprocess.run(
        ["bash", str(REPO / "deploy" / "make_test_certs.sh"), str(d)],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return d


def test_tls_router_only_members_publish(certs: Path, tmp_path: Path) -> None:
    port = free_tcp_port()
    ep = f"tls/localhost:{port}"
    log = tmp_path / "router.log"
    router = spawn(
        ["coordinator.cli", "router", "--listen", ep, "--tls-dir", str(certs), "--members", "swarm-member"],
        log,
    )
    sessions: list[zenoh.Session] = []

    def client(pairs: list[tuple[str, str]]) -> zenoh.Session:
        s = zenoh.open(make_config(mode="client", connect=[ep], cfg_pairs=pairs))
        sessions.append(s)
        return s

    try:
        assert wait_for_line(log, "listening on", 20), log.read_text()
        got: list[bytes] = []
        member = client(tls_client_pairs(certs, "swarm-member"))
        member.declare_subscriber("swarmx/plan/*", lambda s: got.append(bytes(s.payload.to_bytes())))
        intruder = client(tls_client_pairs(certs, "intruder"))  # the swarm's CA, but not a member
        time.sleep(0.5)
        for _ in range(5):
            intruder.put("swarmx/plan/d1", b"forged")
        time.sleep(0.3)
        client(tls_client_pairs(certs, "swarm-member")).put("swarmx/plan/d1", b"genuine")
        deadline = time.monotonic() + 5
        while b"genuine" not in got and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert got == [b"genuine"]  # the member's plan arrives; the intruder's puts were denied by the router
        for pairs in (
            tls_client_pairs(certs, "rogue", ca="rogue-ca.pem"),  # a certificate of another CA
            [("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))],
        ):  # none
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                client(pairs)
        print(json.dumps({"tls_member_received": len(got), "intruder_puts_delivered": got.count(b"forged")}))
    finally:
        for s in sessions:
            s.close()
        stop([router])
