#!/usr/bin/env python3
"""Parses every manifest of deploy/ (python3-yaml) and checks what the deployment promises.

Kubernetes (deploy/k8s, kustomize base and overlays): native gRPC readiness and liveness probes
on 50051, resource requests and limits, a read-only root filesystem, non-root; a Service and a
headless one; a CPU HorizontalPodAutoscaler; a PodDisruptionBudget; a ConfigMap whose every key
reaches a flag; a Secret for the database URI; a termination grace period
longer than the server's drain. Compose: two replicas on PostgreSQL, Prometheus scraping both.
Dockerfile: two stages on Debian 12, non-root, volume, ports, HEALTHCHECK through iamri-health,
an entrypoint listening on every interface. The rendered objects: check_kustomize.py.

Usage: check_manifests.py DEPLOY_DIR
"""
import json
import os
import re
import sys

import yaml

GRPC_PORT = 50051
METRICS_PORT = 9464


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


def load_all(path):
    with open(path, encoding="utf-8") as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


def duration_seconds(text):
    match = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|m)", text)
    if not match:
        return None
    scale = {"ms": 0.001, "s": 1, "m": 60}[match.group(2)]
    return float(match.group(1)) * scale


def check_kustomization(c, folder, documents=None):
    """Every resource, component and patch a kustomization names exists, and every patch and
    merging generator targets a resource; returns its documents. A component (kind Component)
    is checked against the documents it is applied to."""
    kustomization = load_all(os.path.join(folder, "kustomization.yaml"))[0]
    kind = "Kustomization" if documents is None else "Component"
    c.check(kustomization.get("kind") == kind, f"{folder}: kind {kind}")
    documents = [] if documents is None else documents
    for resource in kustomization.get("resources", []):
        path = os.path.join(folder, resource)
        if not c.check(os.path.exists(path), f"{folder}: resource {resource} exists"):
            continue
        if os.path.isdir(path):
            documents += check_kustomization(c, path)
        else:
            documents += load_all(path)
    for component in kustomization.get("components", []):
        path = os.path.join(folder, component)
        if c.check(os.path.isdir(path), f"{folder}: component {component} exists"):
            check_kustomization(c, path, documents)
    for patch in kustomization.get("patches", []):
        path = os.path.join(folder, patch["path"])
        if not c.check(os.path.exists(path), f"{folder}: patch {patch['path']} exists"):
            continue
        # A JSON patch (a list of operations) names its target; a strategic-merge patch is one.
        targets = [patch["target"]] if "target" in patch else [
            {"kind": doc["kind"], "name": doc["metadata"]["name"]} for doc in load_all(path)]
        for target in targets:
            c.check(any(d["kind"] == target["kind"] and d["metadata"]["name"] == target["name"]
                        for d in documents),
                    f"{folder}: patch {patch['path']} targets a base resource")
    for generator in ("configMapGenerator", "secretGenerator"):
        for entry in kustomization.get(generator, []):
            if entry.get("behavior") in ("merge", "replace"):
                c.check(any(d["metadata"]["name"] == entry["name"] for d in documents),
                        f"{folder}: {generator} {entry['name']} merges into a base resource")
    return documents


def check_kubernetes(c, base_docs):
    by_kind = {}
    for doc in base_docs:
        by_kind.setdefault(doc["kind"], []).append(doc)
    deployments = by_kind.get("Deployment", [])
    if not c.check(len(deployments) == 1, "one Deployment"):
        return
    deployment = deployments[0]
    pod = deployment["spec"]["template"]["spec"]
    labels = deployment["spec"]["template"]["metadata"]["labels"]
    c.check(all(labels.get(k) == v
                for k, v in deployment["spec"]["selector"]["matchLabels"].items()),
            "Deployment selector matches its pod labels")
    container = pod["containers"][0]
    for probe in ("readinessProbe", "livenessProbe"):
        c.check(container.get(probe, {}).get("grpc", {}).get("port") == GRPC_PORT,
                f"{probe} is a native gRPC probe on {GRPC_PORT}")
    resources = container.get("resources", {})
    for bound in ("requests", "limits"):
        c.check({"cpu", "memory"} <= set(resources.get(bound, {})), f"resources.{bound} cpu+memory")
    security = container.get("securityContext", {})
    c.check(security.get("readOnlyRootFilesystem") is True, "read-only root filesystem")
    c.check(security.get("allowPrivilegeEscalation") is False, "no privilege escalation")
    c.check(pod.get("securityContext", {}).get("runAsNonRoot") is True and
            pod["securityContext"].get("runAsUser", 0) != 0, "pod runs as non-root")
    ports = {p["containerPort"] for p in container.get("ports", [])}
    c.check({GRPC_PORT, METRICS_PORT} <= ports, "container ports gRPC and metrics")

    configmaps = {d["metadata"]["name"]: d for d in by_kind.get("ConfigMap", [])}
    secrets = {d["metadata"]["name"]: d for d in by_kind.get("Secret", [])}
    env_from = [e["configMapRef"]["name"] for e in container.get("envFrom", [])
                if "configMapRef" in e]
    c.check(len(env_from) == 1 and env_from[0] in configmaps, "ConfigMap of flags in envFrom")
    args = " ".join(container.get("args", []))
    flags = configmaps.get(env_from[0] if env_from else "", {}).get("data", {})
    for key in flags:
        c.check(f"$({key})" in args, f"ConfigMap key {key} reaches a flag")
    store_env = [e for e in container.get("env", []) if e["name"] == "IAMRI_STORE"]
    c.check(bool(store_env) and "secretKeyRef" in store_env[0].get("valueFrom", {}) and
            store_env[0]["valueFrom"]["secretKeyRef"]["name"] in secrets and
            "--store=$(IAMRI_STORE)" in args, "database URI from a Secret into --store")
    grace = duration_seconds(flags.get("IAMRI_GRACE_PERIOD", ""))
    c.check(grace is not None and pod.get("terminationGracePeriodSeconds", 30) > grace,
            "terminationGracePeriodSeconds exceeds the server's --grace-period")

    services = by_kind.get("Service", [])
    selects = [s for s in services
               if all(labels.get(k) == v for k, v in s["spec"]["selector"].items())]
    c.check(any(s["spec"].get("clusterIP") != "None" for s in selects), "a Service")
    c.check(any(s["spec"].get("clusterIP") == "None" for s in selects), "a headless Service")
    for s in selects:
        c.check(any(p["port"] == GRPC_PORT for p in s["spec"]["ports"]),
                f"Service {s['metadata']['name']} serves gRPC on {GRPC_PORT}")
    hpas = by_kind.get("HorizontalPodAutoscaler", [])
    c.check(any(h["spec"]["scaleTargetRef"]["name"] == deployment["metadata"]["name"] and
                any(m.get("resource", {}).get("name") == "cpu" for m in h["spec"]["metrics"])
                for h in hpas), "a CPU HorizontalPodAutoscaler of the Deployment")
    pdbs = by_kind.get("PodDisruptionBudget", [])
    c.check(any(all(labels.get(k) == v for k, v in p["spec"]["selector"]["matchLabels"].items())
                for p in pdbs), "a PodDisruptionBudget of the pods")


def check_compose(c, deploy_dir):
    compose = load_all(os.path.join(deploy_dir, "compose.yaml"))[0]
    services = compose["services"]
    replicas = [name for name, s in services.items()
                if any(str(a).startswith("--store=postgresql://") for a in s.get("command", []))]
    c.check(len(replicas) == 2, "compose: two replicas on PostgreSQL")
    for name in replicas:
        command = [str(a) for a in services[name]["command"]]
        c.check({"--listen=0.0.0.0", "--metrics-listen=0.0.0.0",
                 f"--metrics-port={METRICS_PORT}"} <= set(command),
                f"compose: {name} serves gRPC and /metrics on every interface")
    c.check(any(str(s.get("image", "")).startswith("postgres:15") for s in services.values()),
            "compose: a PostgreSQL 15 service")
    prometheus = [s for s in services.values() if "prometheus" in str(s.get("image", ""))]
    if c.check(len(prometheus) == 1, "compose: a Prometheus"):
        config = load_all(os.path.join(deploy_dir, "prometheus.yml"))[0]
        targets = {t for job in config["scrape_configs"] for sc in job["static_configs"]
                   for t in sc["targets"]}
        c.check(targets == {f"{r}:{METRICS_PORT}" for r in replicas},
                "compose: Prometheus scrapes both replicas")


def check_dockerfile(c, deploy_dir):
    text = open(os.path.join(deploy_dir, "Dockerfile"), encoding="utf-8").read()
    stages = re.findall(r"^FROM (\S+)", text, re.MULTILINE)
    c.check(stages == ["debian:12", "debian:12-slim"], "Dockerfile: debian:12 -> debian:12-slim")
    user = re.findall(r"^USER (\S+)", text, re.MULTILINE)
    c.check(bool(user) and user[-1].split(":")[0] not in ("0", "root"), "Dockerfile: non-root")
    c.check(re.search(r"^VOLUME ", text, re.MULTILINE) is not None, "Dockerfile: a volume")
    exposed = set(re.findall(r"^EXPOSE (.*)$", text, re.MULTILINE)[0].split())
    c.check({str(GRPC_PORT), str(METRICS_PORT)} <= exposed, "Dockerfile: ports")
    c.check(re.search(r"^HEALTHCHECK .*\n?.*\"iamri-health\"", text, re.MULTILINE)
            is not None, "Dockerfile: HEALTHCHECK through iamri-health")
    entrypoint = re.search(r"^ENTRYPOINT (\[[^]]*\])", text, re.MULTILINE)
    words = json.loads(entrypoint.group(1).replace("\\\n", "")) if entrypoint else []
    for flag in ("--listen=0.0.0.0", "--metrics-listen=0.0.0.0"):
        c.check(flag in words, f"Dockerfile: the entrypoint passes {flag}")


def main():
    deploy_dir = sys.argv[1]
    c = Checker()
    k8s = os.path.join(deploy_dir, "k8s")
    manifests = 0
    for root, _, files in os.walk(k8s):
        for name in files:
            if name.endswith((".yaml", ".yml")):
                load_all(os.path.join(root, name))  # Every manifest parses.
                manifests += 1
    base = check_kustomization(c, os.path.join(k8s, "base"))
    check_kubernetes(c, base)
    overlays = os.path.join(k8s, "overlays")
    for overlay in sorted(os.listdir(overlays)):
        check_kustomization(c, os.path.join(overlays, overlay))
    check_compose(c, deploy_dir)
    check_dockerfile(c, deploy_dir)
    print(f"{manifests} Kubernetes manifests parsed")
    for failure in c.failed:
        print("FAILED:", failure)
    print(f"{c.passed} passed, {len(c.failed)} failed")
    return 1 if c.failed else 0


if __name__ == "__main__":
    sys.exit(main())
