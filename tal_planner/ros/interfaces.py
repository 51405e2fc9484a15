"""ROS 2 message types without a ROS workspace: the installed distro, the interface files
(`.msg`/`.srv` under each package's share/ directory), the full message definition rosbag2
stores as a schema (the top-level text and every dependency), the type hash (RIHS01), and the
Python message class of a type name.
"""
from __future__ import annotations

import importlib
import json
import os
import re
import sys
from pathlib import Path

SEPARATOR = "=" * 80


def installed_ros_distro() -> str:
    """The ROS 2 distribution of the installed rclpy: the ``ros-<distro>-rclpy`` metapackage if
    one is installed, else rclpy's major version (7 Jazzy, 9 Kilted); ``ROS_DISTRO`` from the
    environment only if neither tells (bags record it as ``ros_distro``)."""
    from importlib import metadata
    for distro in ("jazzy", "kilted", "rolling", "humble"):
        try:
            metadata.version(f"ros-{distro}-rclpy")
            return distro
        except metadata.PackageNotFoundError:
            pass
    try:
        major = int(metadata.version("ros-rclpy").split(".")[0])
        return {7: "jazzy", 9: "kilted"}[major]
    except (metadata.PackageNotFoundError, ValueError, KeyError):
        pass
    return os.environ.get("ROS_DISTRO", "") or "unknown"


def _share_prefixes() -> list[Path]:
    prefixes: list[Path] = []
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if p:
            prefixes.append(Path(p))
    prefixes += [Path(sys.prefix), Path(sys.base_prefix)]
    seen, out = set(), []
    for p in prefixes:
        if p not in seen:
            seen.add(p)
            out.append(p)
    return out


def split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Name' or 'pkg/Name' -> ('pkg', 'msg', 'Name')."""
    parts = type_name.strip().split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise ValueError(f"not a ROS message type name: {type_name!r}")


def find_interface_file(type_name: str, ext: str = "msg") -> Path:
    """Path of ``<prefix>/share/<pkg>/<msg>/<Name>.<ext>`` for an installed type."""
    pkg, sub, name = split_type(type_name)
    for prefix in _share_prefixes():
        f = prefix / "share" / pkg / sub / f"{name}.{ext}"
        if f.is_file():
            return f
    try:  # any other install (ament index)
        from ament_index_python.packages import get_package_share_directory
        f = Path(get_package_share_directory(pkg)) / sub / f"{name}.{ext}"
        if f.is_file():
            return f
    except Exception:  # noqa: BLE001 - not installed / not found
        pass
    raise FileNotFoundError(f"no {name}.{ext} for {type_name} under share/{pkg}/{sub}/")


def _field_types(text: str) -> list[str]:
    """Non-primitive field types named in a .msg text (constants and comments skipped)."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2:
            continue
        typ = re.sub(r"\[.*?\]$", "", parts[0])        # arrays / sequences
        typ = re.sub(r"<=\d+$", "", typ)                # bounded strings
        if "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
            continue                                    # constant
        if typ in _PRIMITIVES:
            continue
        out.append(typ)
    return out


def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` schema text of a type, nested definitions included (rosbag2 form)."""
    pkg, _, name = split_type(type_name)
    root = find_interface_file(type_name).read_text()
    deps: list[tuple[str, str]] = []
    seen = {f"{pkg}/{name}"}

    def visit(text: str, own_pkg: str) -> None:
        for typ in _field_types(text):
            if "/" in typ:
                dpkg, _, dname = split_type(typ)
            else:
                dpkg, dname = own_pkg, typ
            key = f"{dpkg}/{dname}"
            if key in seen:
                continue
            seen.add(key)
            dtext = find_interface_file(f"{dpkg}/msg/{dname}").read_text()
            deps.append((key, dtext))
            visit(dtext, dpkg)

    visit(root, pkg)
    out = root.rstrip("\n")
    for key, dtext in deps:
        out += f"\n{SEPARATOR}\nMSG: {key}\n{dtext.rstrip(chr(10))}"
    return out + "\n"


def type_hash(type_name: str) -> str:
    """RIHS01 type hash from ``share/<pkg>/msg/<Name>.json`` ('' if unknown)."""
    try:
        data = json.loads(find_interface_file(type_name, "json").read_text())
    except (FileNotFoundError, ValueError):
        return ""
    full = "/".join(split_type(type_name))
    for h in data.get("type_hashes", []):
        if h.get("type_name") == full:
            return h.get("hash_string", "")
    return ""


def type_name_of(msg_or_cls) -> str:
    """'pkg/msg/Name' of a generated message class or instance."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    mod = cls.__module__.split(".")                     # pkg.msg._name
    return f"{mod[0]}/{mod[1]}/{cls.__name__}"


def get_message_class(type_name: str):
    """Installed message class of 'pkg/msg/Name' (rosidl_runtime_py if present, else importlib)."""
    try:
        from rosidl_runtime_py.utilities import get_message  # not in the wheel set today
        return get_message("/".join(split_type(type_name)))
    except ImportError:
        pass
    pkg, sub, name = split_type(type_name)
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}
ROS_DISTRO = installed_ros_distro()
