"""The CMU files shipped inside the package: present, unmodified, attributed, self-contained."""

from __future__ import annotations

import doctest
import hashlib
import re
from pathlib import Path

import pytest

import mocap

DATA = Path(mocap.__file__).parent / "data"


def _readme_sha256() -> dict[str, str]:
    text = (DATA / "README.md").read_text()
    return {name: digest for digest, name in re.findall(r"^([0-9a-f]{64})  (\S+)$", text, re.M)}


def test_shipped_files_are_inside_the_package():
    names = mocap.SHIPPED_TAKES + mocap.SHIPPED_SKELETONS
    assert len(names) == 10
    for name in names:
        path = mocap.shipped(name)
        assert path.parent == DATA and path.is_file()
    for take in mocap.SHIPPED_TAKES:  # every take's CMU-named skeleton is shipped beside it
        assert mocap.find_skeleton(mocap.shipped(take)).name in mocap.SHIPPED_SKELETONS


def test_checksums_and_attribution():
    digests = _readme_sha256()
    assert sorted(digests) == sorted(mocap.SHIPPED_TAKES + mocap.SHIPPED_SKELETONS)
    for name, digest in digests.items():
        assert hashlib.sha256((DATA / name).read_bytes()).hexdigest() == digest, name
    readme = (DATA / "README.md").read_text()
    assert "The data used in this project was obtained from mocap.cs.cmu.edu." in readme
    assert "The database was created with funding from NSF EIA-0196217." in readme


def test_package_never_reads_shared():
    for source in Path(mocap.__file__).parent.glob("*.py"):
        text = source.read_text()
        assert "../shared" not in text and "shared/data" not in text, source


def test_module_examples():
    result = doctest.testmod(mocap, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


@pytest.mark.shared
def test_byte_identical_to_the_shared_copies(shared_data):
    for name in mocap.SHIPPED_TAKES + mocap.SHIPPED_SKELETONS:
        assert (DATA / name).read_bytes() == (shared_data / "mocap" / name).read_bytes(), name


@pytest.mark.shared
def test_every_shared_cmu_skeleton_reads(shared_data):
    # includes 131.asf / 135.asf with their non-standard ``:namespace`` line
    for asf in sorted((shared_data / "mocap").glob("*.asf")):
        sk = mocap.read_asf(asf)
        assert (sk.n_bones, sk.n_channels) == (31, 62), asf
    motion = mocap.read_motion(shared_data / "mocap" / "131_07.amc")
    assert motion.n_frames == 691 and motion.skeleton.source.endswith("131.asf")
