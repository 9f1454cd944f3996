"""Admission: mutual TLS and access control from bridge/assets/zenoh-secure.json5, on loopback.

Certificates are made here with the openssl command line (a CA, the planner, the two identities the shipped
file admits, and a stranger whose certificate the same CA signed: TLS lets it in, access control does not).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import cv2
import pytest
from linkvla.bridge import payloads as pl
from linkvla.bridge.link_options import ZenohOptions
from linkvla.bridge.service import Keys, PlanService
from linkvla.runtime import Engine
from linkvla.sim.render import road_frame

zenoh = pytest.importorskip("zenoh")
if shutil.which("openssl") is None:
    pytest.skip("the openssl command makes this test's certificates and is not installed", allow_module_level=True)

SHIPPED = Path(__file__).parents[2] / "bridge" / "assets" / "zenoh-secure.json5"
JPEG = cv2.imencode(".jpg", road_frame(0.001))[1].tobytes()
IDENTITIES = ("planner", "linkvla-inputs", "linkvla-controller", "stranger")


def _certificates(d: Path) -> None:
    def run(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=linkvla-test-ca")
    (d / "ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                           "extendedKeyUsage=serverAuth,clientAuth\n")
    for cn in IDENTITIES:
        run("req", *ec, "-keyout", f"{cn}.key", "-out", f"{cn}.csr", "-subj", f"/CN={cn}")
        run("x509", "-req", "-in", f"{cn}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", f"{cn}.pem", "-days", "1", "-extfile", "ext")


def _client(d: Path, cn: str, port: int):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    conf.insert_json5("transport/link/tls", json.dumps({
        "root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True, "verify_name_on_connect": True,
        "connect_private_key": str(d / f"{cn}.key"), "connect_certificate": str(d / f"{cn}.pem")}))
    return zenoh.open(conf)


def _until(condition, timeout=10.0):
    end = time.monotonic() + timeout
    while not condition() and time.monotonic() < end:
        time.sleep(0.05)
    return condition()


def test_only_the_admitted_identities_reach_the_planner_and_read_its_plans(bundles, tmp_path, loopback):
    free_port, _ = loopback
    _certificates(tmp_path)
    config = tmp_path / "secure.json5"
    config.write_text(SHIPPED.read_text().replace("/etc/linkvla/tls/", f"{tmp_path}/").replace("linkvla/car0", "linkvla/sec"))
    port = free_port()
    opts = ZenohOptions(listen=(f"tls/127.0.0.1:{port}",), config_file=str(config), multicast_scouting=False)
    keys = Keys.under("linkvla/sec")
    session = zenoh.open(opts.config())
    service = PlanService(Engine.load(bundles["int8"]), session, keys).start()
    clients = {cn: _client(tmp_path, cn, port) for cn in IDENTITIES[1:]}
    plans = {cn: [] for cn in clients}
    for cn, c in clients.items():
        c.declare_subscriber(keys.plan, lambda s, cn=cn: plans[cn].append(json.loads(s.payload.to_bytes())))

    def status(cn="linkvla-inputs"):
        replies = [r for r in clients[cn].get(keys.status, timeout=2.0) if r.ok is not None]
        return json.loads(replies[0].ok.payload.to_bytes()) if replies else None

    try:
        assert _until(lambda: status() is not None), "the admitted input publisher cannot query the status"
        assert status("stranger") is None  # connected (its certificate is the CA's), but not answered
        stranger = clients["stranger"]
        stranger.put(keys.target, b"5,25")
        stranger.put(keys.camera, JPEG, attachment=pl.ATTACHMENT.pack(666, 666))
        time.sleep(1.5)
        s = status()
        assert s["frames_in"] == 0 and s["malformed"] == 0 and s["inputs"]["target"] != [[5.0, 25.0]]  # never reached it
        clients["linkvla-inputs"].put(keys.target, b"25,-3")
        clients["linkvla-inputs"].put(keys.camera, JPEG, attachment=pl.ATTACHMENT.pack(7, 7))
        assert _until(lambda: plans["linkvla-controller"]), "the controller got no plan"
        assert [p["seq"] for p in plans["linkvla-controller"]] == [7]
        assert status()["inputs"]["target"] == [[25.0, -3.0]]
        time.sleep(0.5)
        assert plans["stranger"] == [] and plans["linkvla-inputs"] == []  # the plan is the controller's to read
    finally:
        service.stop()
        for c in clients.values():
            c.close()
        session.close()
