"""Writes that cannot destroy what they should not: device nodes, pipes, descriptor links, read-only
files, outputs that are inputs or each other, folders of outputs, FMU archives that unpack too far.

Every refusal: its exit code, one line on stderr naming the path, no traceback, nothing destroyed.
"""

import os
import stat
import subprocess
import zipfile

import pytest

from cli_runner import run_cli
from dynotools.errors import InputError
from dynotools.fileio import atomic_write, check_distinct_paths, output_target, staged_folder

GOOD = b"time_s,speed_kmh\n0,0\n1,2\n2,0\n"


def refused(result, code, *words):
    assert result.returncode == code, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert str(word) in lines[0], lines[0]
    return lines[0]


def listing(folder):
    return sorted(os.listdir(folder))


# ------------------------------------------------------------------------------ targets that are not files

def test_a_device_node_is_refused_not_replaced(tmp_path):
    node = tmp_path / "null.csv"
    done = subprocess.run(["mknod", str(node), "c", "1", "3"], capture_output=True)
    if done.returncode != 0:
        pytest.skip("mknod needs root")
    refused(run_cli("resample", "nedc", "--step-s", "1", "-o", node), 2, node, "character device")
    assert stat.S_ISCHR(os.lstat(node).st_mode)
    assert listing(tmp_path) == ["null.csv"]


def test_a_pipe_is_refused(tmp_path):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    refused(run_cli("resample", "nedc", "--step-s", "1", "-o", fifo), 2, fifo, "pipe")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and listing(tmp_path) == ["pipe.csv"]


@pytest.mark.parametrize("target", ["/proc/self/fd/1", "/dev/stdout"])
def test_a_link_to_a_file_descriptor_is_refused(target, tmp_path):
    link = tmp_path / "out.csv"
    link.symlink_to(target)
    refused(run_cli("resample", "nedc", "--step-s", "1", "-o", link), 2, link, "file descriptor")
    assert os.readlink(link) == target
    refused(run_cli("resample", "nedc", "--step-s", "1", "-o", target), 2, target)


def test_a_read_only_file_is_refused_even_for_root(tmp_path):
    out = tmp_path / "kept.csv"
    out.write_bytes(GOOD)
    out.chmod(0o444)
    refused(run_cli("resample", "nedc", "--step-s", "1", "-o", out), 2, out, "read-only")
    assert out.read_bytes() == GOOD and listing(tmp_path) == ["kept.csv"]
    with pytest.raises(InputError, match="read-only"):
        output_target(out)


def test_a_symlink_to_a_regular_file_is_followed_and_kept(tmp_path):
    real = tmp_path / "real.csv"
    real.write_bytes(GOOD)
    link = tmp_path / "link.csv"
    link.symlink_to("real.csv")
    result = run_cli("resample", "nedc", "--step-s", "1", "-o", link)
    assert result.returncode == 0, result.stderr
    assert link.is_symlink() and os.readlink(link) == "real.csv"
    assert real.read_text().startswith("time_s,speed_kmh") and len(real.read_bytes()) > len(GOOD)
    assert listing(tmp_path) == ["link.csv", "real.csv"]


def test_a_directory_target_is_refused(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        output_target(tmp_path)


# ------------------------------------------------------------------------------ outputs that are inputs

def test_two_outputs_of_one_command_on_the_same_file_are_refused(tmp_path):
    out = tmp_path / "x.csv"
    out.write_bytes(GOOD)
    refused(run_cli("transform", "nedc", "-o", out, "--report", out), 2, out, "-o", "--report")
    assert out.read_bytes() == GOOD
    other = tmp_path / "sub" / ".." / "x.csv"    # the same file by another name
    refused(run_cli("transform", "nedc", "-o", out, "--plot", other), 2, "--plot")
    refused(run_cli("simulate", "nedc", "-o", out, "--plot", out), 2, out, "--plot")
    assert out.read_bytes() == GOOD and listing(tmp_path) == ["x.csv"]


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_an_output_that_is_an_input_is_refused(how, tmp_path):
    cycle = tmp_path / "drive.csv"
    cycle.write_bytes(GOOD)
    given = {"same": cycle, "symlink": tmp_path / "alias.csv", "hardlink": tmp_path / "hard.csv"}[how]
    if how == "symlink":
        given.symlink_to(cycle.name)
    elif how == "hardlink":
        os.link(cycle, given)
    before = listing(tmp_path)
    refused(run_cli("resample", given, "--step-s", "0.5", "-o", cycle), 2, cycle, "input")
    refused(run_cli("show", given, "--plot", cycle), 2, cycle, "input")
    refused(run_cli("transform", given, "--like", "nedc", "-o", cycle), 2, cycle, "input")
    refused(run_cli("generate", "--from", given, "--duration-s", "60", "-o", cycle), 2, cycle, "input")
    assert cycle.read_bytes() == GOOD and listing(tmp_path) == before


def test_an_input_inside_an_output_folder_is_refused(tmp_path):
    folder = tmp_path / "gen"
    folder.mkdir()
    drive = folder / "markov_001.csv"
    drive.write_bytes(GOOD)
    refused(run_cli("generate", "--from", drive, "--duration-s", "60", "-n", "2", "-o", folder), 2,
            folder, "holds the input")
    assert drive.read_bytes() == GOOD and listing(folder) == ["markov_001.csv"]


def test_check_distinct_paths_names_what_collides(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_bytes(GOOD)
    check_distinct_paths(inputs=["nedc", a], outputs={"-o": b, "--report": tmp_path / "b.json", "--plot": None})
    with pytest.raises(InputError, match=r"b\.csv \(--report\): is also the output .*b\.csv \(-o\)"):
        check_distinct_paths(outputs={"-o": b, "--report": b})
    with pytest.raises(InputError, match=r"a\.csv \(-o\): is also the input .*a\.csv \(CYCLE\)"):
        check_distinct_paths(inputs={"CYCLE": a}, outputs={"-o": a})
    with pytest.raises(InputError, match="holds the input"):
        check_distinct_paths(inputs=[("--from", a)], output_dirs={"-o": tmp_path})


# ------------------------------------------------------------------------------ folders of outputs

def generate_into(folder, n, duration_s=120, seed=1):
    return run_cli("generate", "--from", "ftp75", "--duration-s", duration_s, "--seed", seed, "-n", n,
                   "-o", folder)


def test_generate_replaces_an_older_output_whole(tmp_path):
    folder = tmp_path / "gen"
    assert generate_into(folder, 5).returncode == 0
    assert listing(folder) == [f"markov_00{i}.csv" for i in range(1, 6)]
    old = (folder / "markov_001.csv").read_bytes()
    result = generate_into(folder, 3, seed=2)
    assert result.returncode == 0, result.stderr
    assert listing(folder) == ["markov_001.csv", "markov_002.csv", "markov_003.csv"]   # no older file left
    assert (folder / "markov_001.csv").read_bytes() != old
    assert listing(tmp_path) == ["gen"]                                                # no staging left


@pytest.mark.parametrize("blocker", ["file", "folder"])
def test_generate_refuses_a_folder_it_did_not_write_and_leaves_it(blocker, tmp_path):
    folder = tmp_path / "gen"
    folder.mkdir()
    if blocker == "file":
        (folder / "notes.txt").write_text("mine\n")
    else:
        (folder / "markov_003.csv").mkdir()
    before = listing(folder)
    refused(generate_into(folder, 3), 2, folder, "notes.txt" if blocker == "file" else "markov_003.csv")
    assert listing(folder) == before and listing(tmp_path) == ["gen"]


def test_generate_count_is_bounded(tmp_path):
    refused(generate_into(tmp_path / "gen", 100000), 2, "1000")
    assert listing(tmp_path) == []


def test_generate_shows_progress_for_many_cycles(tmp_path):
    result = generate_into(tmp_path / "gen", 20, duration_s=60)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("generating")]
    assert 5 <= len(lines) <= 12 and lines[-1].split()[2] == "20/20"     # a line every 10 %, not every cycle
    assert generate_into(tmp_path / "few", 3).stderr == ""


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_generate_on_a_full_disk_leaves_the_older_output_whole(small_disk):
    folder = small_disk / "gen"
    assert generate_into(folder, 3).returncode == 0
    before = {name: (folder / name).read_bytes() for name in listing(folder)}
    refused(generate_into(folder, 3, duration_s=3000), 2, folder, "No space left on device")
    assert {name: (folder / name).read_bytes() for name in listing(folder)} == before
    assert listing(small_disk) == ["gen"]


def test_variants_replace_an_older_family_whole(tmp_path):
    folder = tmp_path / "family"
    folder.mkdir()
    for k in range(1, 6):
        (folder / f"variant_{k:03d}.csv").write_bytes(GOOD)
    (folder / "family.json").write_text("{}\n")
    result = run_cli("variants", "ece15", "-n", "2", "-o", folder, "--quiet")
    assert result.returncode == 0, result.stderr
    assert listing(folder) == ["family.json", "family.png", "variant_001.csv", "variant_002.csv"]
    assert (folder / "variant_001.csv").read_bytes() != GOOD
    assert listing(tmp_path) == ["family"]


def test_variants_refuse_a_folder_that_is_not_a_family(tmp_path):
    folder = tmp_path / "family"
    folder.mkdir()
    (folder / "report.docx").write_bytes(b"mine")
    refused(run_cli("variants", "ece15", "-n", "2", "-o", folder, "--quiet"), 2, folder, "report.docx")
    assert listing(folder) == ["report.docx"] and listing(tmp_path) == ["family"]


def test_a_staged_folder_that_fails_leaves_nothing(tmp_path):
    folder = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with staged_folder(folder, lambda name: True) as staging:
            with atomic_write(staging / "a.csv") as handle:
                handle.write("half")
            raise RuntimeError("the work failed")
    assert listing(tmp_path) == []


# ------------------------------------------------------------------------------ FMU archives

def fmu_with_extra(path, name, write):
    from dynotools.fmu.build import default_fmu

    with zipfile.ZipFile(default_fmu()) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        with dst.open(name, "w", force_zip64=True) as handle:
            write(handle)


def test_an_fmu_that_unpacks_to_gigabytes_is_refused_before_extraction(tmp_path):
    bomb = tmp_path / "bomb.fmu"
    zeros = b"\0" * (1 << 24)
    fmu_with_extra(bomb, "resources/zeros.bin", lambda h: [h.write(zeros) for _ in range(128)])  # 2 GiB
    assert bomb.stat().st_size < 4 * 2**20
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    result = run_cli("simulate", "ece15", "--fmu", bomb, env={"TMPDIR": str(scratch)}, timeout=120)
    refused(result, 6, bomb, "2048 MiB", "512 MiB")
    assert listing(scratch) == []


def test_a_failed_fmu_extraction_leaves_nothing_in_tmpdir(small_disk, tmp_path):
    big = tmp_path / "big.fmu"
    fmu_with_extra(big, "resources/data.bin", lambda h: h.write(os.urandom(1 << 20)))   # 1 MiB > the disk
    result = run_cli("simulate", "ece15", "--fmu", big, env={"TMPDIR": str(small_disk)}, timeout=120)
    refused(result, 6, big, "cannot extract", "No space left on device")
    assert listing(small_disk) == []
