#!/usr/bin/env python3
"""The runtime stage of deploy/Dockerfile installs what the binaries load.

ldd lists every shared library the built binaries load; dpkg -S names the Debian package of
each. Every such package must be in the Dockerfile's RUNTIME_PACKAGES or come with one of them
(their Depends and Pre-Depends, followed recursively), and every package of RUNTIME_PACKAGES must
hold a library that a binary loads (no stale entry). No Docker engine is needed.

Usage: check_runtime_packages.py --dockerfile deploy/Dockerfile BINARY...
"""
import argparse
import os
import re
import subprocess
import sys


def runtime_packages(dockerfile):
    text = open(dockerfile, encoding="utf-8").read().replace("\\\n", " ")
    match = re.search(r'^ARG RUNTIME_PACKAGES="([^"]*)"', text, re.MULTILINE)
    if not match:
        sys.exit(f"{dockerfile}: no ARG RUNTIME_PACKAGES=\"...\" line")
    return set(match.group(1).split())


def loaded_libraries(binary):
    out = subprocess.run(["ldd", binary], check=True, capture_output=True, text=True).stdout
    libraries = set()
    for line in out.splitlines():
        if "not found" in line:
            sys.exit(f"{binary}: {line.strip()}")
        match = re.search(r"=> (/\S+)", line) or re.match(r"\s*(/\S+)", line)
        if match:
            libraries.add(match.group(1))
    return libraries


def spellings(path):
    """`path` as dpkg may know it: as given, resolved, and both with and without /usr (merged /usr)."""
    out = []
    for p in (path, os.path.realpath(path)):
        out += [p, p[len("/usr"):] if p.startswith("/usr/") else "/usr" + p]
    return out


def owners(libraries):
    """library -> its package (one dpkg -S call; a library of no package is left out)."""
    candidates = sorted({c for library in libraries for c in spellings(library)})
    result = subprocess.run(["dpkg", "-S"] + candidates, capture_output=True, text=True)
    by_path = {}
    for line in result.stdout.splitlines():
        packages, _, path = line.partition(": ")
        by_path[path.strip()] = packages.split(",")[0].split(":")[0].strip()
    out = {}
    for library in libraries:
        for candidate in spellings(library):
            if candidate in by_path:
                out[library] = by_path[candidate]
                break
    return out


def installed_dependencies():
    """Every installed package -> the installed packages of its Depends and Pre-Depends."""
    out = subprocess.run(
        ["dpkg-query", "-W", "-f", "${Package}\t${Status}\t${Depends}, ${Pre-Depends}\n"],
        check=True, capture_output=True, text=True).stdout
    rows = {}
    for line in out.splitlines():
        package, status, depends = line.split("\t")
        if status.endswith(" installed"):
            rows[package] = depends
    graph = {}
    for package, depends in rows.items():
        deps = set()
        for clause in depends.split(","):
            # "a (>= 1) | b": the alternatives installed here count.
            for alternative in clause.split("|"):
                name = alternative.strip().split(" ")[0].split(":")[0]
                if name in rows:
                    deps.add(name)
        graph[package] = deps
    return graph


def closure(packages, graph):
    seen = set()
    todo = list(packages)
    while todo:
        package = todo.pop()
        if package in seen:
            continue
        if package not in graph:
            sys.exit(f"{package} (in RUNTIME_PACKAGES) is not installed here")
        seen.add(package)
        todo.extend(graph[package] - seen)
    return seen


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dockerfile", required=True)
    parser.add_argument("binaries", nargs="+")
    args = parser.parse_args()
    listed = runtime_packages(args.dockerfile)
    loaded = {}  # package -> a library it holds
    problems = []
    libraries = set()
    for binary in args.binaries:
        libraries |= loaded_libraries(binary)
    package_of = owners(libraries)
    for library in sorted(libraries):
        if library not in package_of:
            problems.append(f"{library} belongs to no Debian package")
        else:
            loaded.setdefault(package_of[library], library)
    installed = closure(listed, installed_dependencies())
    for package, library in sorted(loaded.items()):
        if package not in installed:
            problems.append(f"{package} ({library}) is loaded but neither in RUNTIME_PACKAGES "
                            "nor a dependency of one of them")
    for package in sorted(listed - set(loaded)):
        problems.append(f"{package} is in RUNTIME_PACKAGES but holds no library a binary loads")
    print(f"{len(loaded)} packages hold the {len(args.binaries)} binaries' libraries; "
          f"{len(listed)} listed in {args.dockerfile}, {len(installed)} with their dependencies")
    for problem in problems:
        print("PROBLEM:", problem)
    print(f"{len(loaded) + len(listed) - len(problems)} passed, {len(problems)} failed")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
