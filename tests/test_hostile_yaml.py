"""Hostile YAML beyond ``test_config_loader.py``'s cases: every file gives ConfigError issues, nothing else.

Already covered there: alias bombs, plain aliases, merge keys, empty and
binary files, non-UTF-8, multi-document, control characters, 5000 ``[``,
files over 1 MiB, python tags, unknown keys, wrong values. Added here:
wrong types in every position, huge and non-finite numbers (a 5000-digit
integer trips CPython's int-string limit), deep mappings, non-string and
complex keys, duplicate keys, YAML tags (binary, set, timestamp, omap),
unused anchors, BOMs and UTF-16, NUL bytes, huge strings and very many keys
inside the size cap. Each case must come back as :class:`ConfigError` with
one-line issues naming the file, and ``pmpc config check`` must exit 2
without a traceback.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hw_config import ConfigError, bundled, load_any

ROBOT = bundled("robots/rosbot2.yaml").read_text()
FLEET = bundled("fleets/platoon4-robot.yaml").read_text().replace(
    "../robots/rosbot2.yaml", str(bundled("robots/rosbot2.yaml")))


def _robot(old: str, new: str) -> bytes:
    assert old in ROBOT, old
    return ROBOT.replace(old, new, 1).encode()


def _fleet(old: str, new: str) -> bytes:
    assert old in FLEET, old
    return FLEET.replace(old, new, 1).encode()


CASES = {
    # wrong types
    "mass_is_a_list": _robot("mass_kg: 2.8", "mass_kg: [2.8]"),
    "mass_is_a_mapping": _robot("mass_kg: 2.8", "mass_kg: {kg: 2.8}"),
    "mass_is_a_string": _robot("mass_kg: 2.8", "mass_kg: '2.8'"),
    "mass_is_bool": _robot("mass_kg: 2.8", "mass_kg: true"),
    "mass_is_null": _robot("mass_kg: 2.8", "mass_kg: ~"),
    "rates_is_a_list": _robot("rates_hz:\n", "rates_hz: [1, 2]\nold_rates:\n"),
    "robots_is_a_string": _fleet("robots: [r1, r2, r3, r4]", "robots: r1 r2 r3 r4"),
    "robots_are_numbers": _fleet("robots: [r1, r2, r3, r4]", "robots: [1, 2, 3, 4]"),
    "gaps_are_strings": _fleet("start_gaps_m: [", "start_gaps_m: [a, "),
    "top_level_is_a_scalar": b"42\n",
    "top_level_is_a_string": b"just some text\n",
    # huge and non-finite numbers
    "huge_int_5000_digits": _robot("mass_kg: 2.8", "mass_kg: " + "9" * 5000),
    "huge_float": _robot("mass_kg: 2.8", "mass_kg: 1e999"),
    "tiny_float": _robot("mass_kg: 2.8", "mass_kg: 1e-999"),
    "inf": _robot("mass_kg: 2.8", "mass_kg: .inf"),
    "minus_inf": _robot("watchdog_s: 1.0", "watchdog_s: -.inf"),
    "huge_baud": _robot("serial_baud: 500000", "serial_baud: 99999999999999999999999999999999"),
    "huge_horizon": _fleet("horizon: 10", "horizon: 100000000000"),
    "huge_fleet_list": _fleet("robots: [r1, r2, r3, r4]", "robots: [" + ", ".join(f"r{i}" for i in range(20000)) + "]"),
    # structure
    "deep_mapping": b"kind: robot\nname: " + b"{a: " * 3000 + b"1" + b"}" * 3000 + b"\n",
    "deep_block_mapping": b"kind: robot\n" + b"".join(b"  " * i + b"k:\n" for i in range(2000)) + b"  " * 2000 + b"v\n",
    "integer_key": _robot("mass_kg: 2.8", "mass_kg: 2.8\n12: 3"),
    "null_key": _robot("mass_kg: 2.8", "mass_kg: 2.8\n~: 3"),
    "complex_key": _robot("mass_kg: 2.8", "mass_kg: 2.8\n? [a, b]\n: 3"),
    "mapping_key": _robot("mass_kg: 2.8", "mass_kg: 2.8\n? {a: 1}\n: 3"),
    "duplicate_key": _robot("mass_kg: 2.8", "mass_kg: 2.8\nmass_kg: 3.0"),
    "unused_anchor": _robot("mass_kg: 2.8", "mass_kg: &m 2.8"),
    "many_unknown_keys": _robot("mass_kg: 2.8", "mass_kg: 2.8\n" + "".join(f"junk{i}: {i}\n" for i in range(30000))),
    "huge_string": _robot("name: rosbot2", "name: " + "x" * 900_000),
    # tags
    "binary_tag": _robot("name: rosbot2", "name: !!binary aGVsbG8="),
    "set_tag": _robot("rates_hz:\n", "weird: !!set {a, b}\nrates_hz:\n"),
    "timestamp": _robot("mass_kg: 2.8", "mass_kg: 2001-12-14t21:59:43.10-05:00"),
    "omap_tag": _robot("rates_hz:\n", "weird: !!omap [a: 1]\nrates_hz:\n"),
    "unknown_tag": _robot("mass_kg: 2.8", "mass_kg: !mytag 2.8"),
    "local_tag_object": b"kind: robot\nname: !!python/name:os.system\n",
    # encodings and junk
    "utf8_bom": b"\xef\xbb\xbf" + _robot("mass_kg: 2.8", "mass_kg: -2.8"),
    "utf16": ROBOT.replace("mass_kg: 2.8", "mass_kg: -2.8").encode("utf-16"),
    "nul_bytes": _robot("mass_kg: 2.8", "mass_kg: 2.8\x00\x00"),
    "random_binary": bytes(range(256)) * 64,
    "tabs_indent": _robot("  pose: 20", "\tpose: 20"),
    "only_document_markers": b"---\n...\n---\n",
}


def _issues(path: Path) -> list:
    with pytest.raises(ConfigError) as info:
        load_any(path)
    return info.value.issues


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_file_gives_config_error_issues(tmp_path: Path, name: str) -> None:
    path = tmp_path / f"{name}.yaml"
    path.write_bytes(CASES[name])
    issues = _issues(path)
    assert issues
    for issue in issues:
        text = str(issue)
        assert text.startswith(f"{path}: ") and "\n" not in text and len(text) < 600, text


def test_values_that_are_fine_still_load(tmp_path: Path) -> None:
    """Control: the mutations above start from files that load (so each case is its own mutation)."""
    for name, text in (("r.yaml", ROBOT), ("f.yaml", FLEET)):
        (tmp_path / name).write_text(text)
        load_any(tmp_path / name)


def test_cli_reports_hostile_files_without_traceback(tmp_path: Path) -> None:
    paths = []
    for name in ("huge_int_5000_digits", "deep_mapping", "complex_key", "utf16", "random_binary", "binary_tag"):
        paths.append(tmp_path / f"{name}.yaml")
        paths[-1].write_bytes(CASES[name])
    proc = subprocess.run([sys.executable, "-m", "pmpc", "config", "check", *map(str, paths)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    for p in paths:
        assert f"pmpc config: error: {p}: " in proc.stderr
