#!/usr/bin/env python3
"""Renders deploy/k8s with `kubectl kustomize` and checks the objects a cluster would get.

Rendered: the base, the example overlay, and the tls overlay (in a copy of deploy/k8s with
throwaway tls.crt, tls.key and auth-tokens beside it, as a user puts them). In each: the server
listens on every interface; the gRPC probes are native probes on the port the server serves
health on (--port, or --health-port with TLS); the container declares the gRPC and metrics ports
the flags name, and the Prometheus annotations point at the metrics one; with TLS, the flags'
files lie in a mounted Secret that holds them; resources; the security context (non-root, the
image's uid, read-only root, no privilege escalation, no capabilities); the Services, the
HorizontalPodAutoscaler and the PodDisruptionBudget reach the Deployment's pods, in its namespace.

Needs kubectl with kustomize v4 or later (`labels`, `components`; kubectl 1.21+); exits 77
(skipped) without one.

Usage: check_kustomize.py DEPLOY_DIR
"""
import os
import re
import shutil
import subprocess
import sys
import tempfile

import yaml

SKIPPED = 77


class Checker:
    def __init__(self):
        self.passed = 0
        self.failed = []

    def check(self, condition, what):
        if condition:
            self.passed += 1
        else:
            self.failed.append(what)
        return condition


def kustomize(folder):
    result = subprocess.run(["kubectl", "kustomize", folder], capture_output=True, text=True)
    if result.returncode != 0:
        return None, result.stderr.strip()
    return [d for d in yaml.safe_load_all(result.stdout) if d is not None], ""


def flags_of(args):
    """--name=value arguments -> {name: value} (the last one wins, as for the server)."""
    out = {}
    for arg in args:
        match = re.fullmatch(r"--([a-z0-9_-]+)=(.*)", arg)
        if match:
            out[match.group(1).replace("_", "-")] = match.group(2)
    return out


def selects(selector, labels):
    return bool(selector) and all(labels.get(k) == v for k, v in selector.items())


def image_uid(deploy_dir):
    text = open(os.path.join(deploy_dir, "Dockerfile"), encoding="utf-8").read()
    return int(re.findall(r"^USER (\d+)", text, re.MULTILINE)[-1])


def check_rendered(c, name, docs, uid, tls_expected):
    where = name + ":"
    by_kind = {}
    for doc in docs:
        by_kind.setdefault(doc["kind"], []).append(doc)
    deployments = by_kind.get("Deployment", [])
    if not c.check(len(deployments) == 1, f"{where} one Deployment"):
        return
    deployment = deployments[0]
    namespace = deployment["metadata"].get("namespace")
    template = deployment["spec"]["template"]
    pod = template["spec"]
    labels = template["metadata"].get("labels", {})
    c.check(selects(deployment["spec"]["selector"]["matchLabels"], labels),
            f"{where} the Deployment's selector matches its pods")
    container = pod["containers"][0]
    flags = flags_of(container.get("args", []))
    c.check(flags.get("listen") == "0.0.0.0", f"{where} --listen=0.0.0.0")
    c.check(flags.get("metrics-listen") == "0.0.0.0", f"{where} --metrics-listen=0.0.0.0")
    grpc_port = int(flags.get("port", "0"))
    metrics_port = int(flags.get("metrics-port", "0"))
    tls = "tls-cert" in flags
    c.check(tls == tls_expected, f"{where} TLS {'on' if tls_expected else 'off'}")
    health_port = int(flags["health-port"]) if tls and "health-port" in flags else grpc_port
    c.check(not tls or health_port != grpc_port, f"{where} with TLS, a plaintext health port")
    ports = {p["containerPort"]: p.get("name") for p in container.get("ports", [])}
    for port, what in ((grpc_port, "gRPC"), (metrics_port, "metrics"), (health_port, "health")):
        c.check(port > 0 and port in ports, f"{where} container port {port} ({what})")
    for probe in ("readinessProbe", "livenessProbe"):
        c.check(container.get(probe, {}).get("grpc", {}).get("port") == health_port,
                f"{where} {probe}: a gRPC probe on port {health_port}, where health is served")
    annotations = template["metadata"].get("annotations", {})
    c.check(annotations.get("prometheus.io/port") == str(metrics_port),
            f"{where} Prometheus annotation on --metrics-port {metrics_port}")

    mounts = {m["name"]: m["mountPath"] for m in container.get("volumeMounts", [])}
    volumes = {v["name"]: v for v in pod.get("volumes", [])}
    secrets = {d["metadata"]["name"]: d for d in by_kind.get("Secret", [])}

    def file_of_secret(path):
        """The Secret key that serves `path` through a mounted volume, or None."""
        for volume_name, mount in mounts.items():
            prefix = mount.rstrip("/") + "/"
            volume = volumes.get(volume_name, {})
            if not path.startswith(prefix) or "secret" not in volume:
                continue
            relative = path[len(prefix):]
            items = volume["secret"].get("items")
            keys = [i["key"] for i in items if i["path"] == relative] if items else [relative]
            if keys:
                return volume["secret"]["secretName"], keys[0]
        return None

    for flag in ("tls-cert", "tls-key", "auth-tokens"):
        if flag not in flags:
            continue
        served = file_of_secret(flags[flag])
        if c.check(served is not None, f"{where} --{flag} {flags[flag]} in a mounted Secret"):
            secret_name, key = served
            secret = secrets.get(secret_name)
            # A Secret the overlay does not render (a certificate manager writes it) must be of
            # the type that holds tls.crt and tls.key.
            c.check(secret is None and key in ("tls.crt", "tls.key") or
                    secret is not None and key in {**secret.get("data", {}),
                                                    **secret.get("stringData", {})},
                    f"{where} Secret {secret_name} holds {key}")
    if tls:
        c.check("tls-key" in flags, f"{where} --tls-key beside --tls-cert")

    resources = container.get("resources", {})
    for bound in ("requests", "limits"):
        c.check({"cpu", "memory"} <= set(resources.get(bound, {})),
                f"{where} resources.{bound}: cpu and memory")
    security = container.get("securityContext", {})
    pod_security = pod.get("securityContext", {})
    c.check(security.get("readOnlyRootFilesystem") is True, f"{where} read-only root filesystem")
    c.check(security.get("allowPrivilegeEscalation") is False, f"{where} no privilege escalation")
    c.check(security.get("capabilities", {}).get("drop") == ["ALL"], f"{where} capabilities dropped")
    c.check(pod_security.get("runAsNonRoot") is True and pod_security.get("runAsUser") == uid and
            pod_security.get("fsGroup") == uid, f"{where} runs as the image's user {uid}")
    c.check(mounts.get("data") == "/var/lib/iamri" and "emptyDir" in volumes.get("data", {}),
            f"{where} the image's volume /var/lib/iamri mounted writable")

    def same_namespace(doc):
        return doc["metadata"].get("namespace") == namespace

    services = [s for s in by_kind.get("Service", []) if same_namespace(s)]
    c.check(len(services) == 2 and all(selects(s["spec"]["selector"], labels) for s in services),
            f"{where} both Services select the pods")
    for s in services:
        for port in s["spec"]["ports"]:
            target = port.get("targetPort")
            c.check(target in ports.values() or target in ports,
                    f"{where} Service {s['metadata']['name']} port {port['port']}: a container port")
    hpas = [h for h in by_kind.get("HorizontalPodAutoscaler", []) if same_namespace(h)]
    c.check(len(hpas) == 1 and hpas[0]["spec"]["scaleTargetRef"] == {
        "apiVersion": "apps/v1", "kind": "Deployment", "name": deployment["metadata"]["name"]},
        f"{where} the HorizontalPodAutoscaler scales the Deployment")
    pdbs = [p for p in by_kind.get("PodDisruptionBudget", []) if same_namespace(p)]
    c.check(len(pdbs) == 1 and selects(pdbs[0]["spec"]["selector"]["matchLabels"], labels),
            f"{where} the PodDisruptionBudget selects the pods")


def main():
    deploy_dir = sys.argv[1]
    version = subprocess.run(["kubectl", "version", "--client", "-o", "yaml"],
                             capture_output=True, text=True) if shutil.which("kubectl") else None
    kustomize_version = yaml.safe_load(version.stdout).get("kustomizeVersion", "") \
        if version and version.returncode == 0 else ""
    major = re.match(r"v(\d+)", kustomize_version)
    if not major or int(major.group(1)) < 4:
        print(f"SKIPPED: needs kubectl with kustomize v4+ (found: {kustomize_version or 'none'})")
        return SKIPPED
    uid = image_uid(deploy_dir)
    c = Checker()
    with tempfile.TemporaryDirectory() as tmp:
        k8s = os.path.join(tmp, "k8s")
        shutil.copytree(os.path.join(deploy_dir, "k8s"), k8s)
        tls_overlay = os.path.join(k8s, "overlays", "tls")
        for name, text in (("tls.crt", "CERTIFICATE\n"), ("tls.key", "KEY\n"),
                           ("auth-tokens", "admin " + "0" * 64 + " ci\n")):
            with open(os.path.join(tls_overlay, name), "w", encoding="utf-8") as f:
                f.write(text)
        renders = [("base", False), ("overlays/example", True), ("overlays/tls", True)]
        overlays = sorted(os.listdir(os.path.join(k8s, "overlays")))
        c.check(overlays == ["example", "tls"], f"the overlays checked are all ({overlays})")
        for name, tls in renders:
            docs, error = kustomize(os.path.join(k8s, name))
            if c.check(docs is not None, f"kubectl kustomize {name} renders: {error}"):
                print(f"{name}: {len(docs)} objects rendered")
                check_rendered(c, name, docs, uid, tls)
    for failure in c.failed:
        print("FAILED:", failure)
    print(f"{c.passed} passed, {len(c.failed)} failed")
    return 1 if c.failed else 0


if __name__ == "__main__":
    sys.exit(main())
