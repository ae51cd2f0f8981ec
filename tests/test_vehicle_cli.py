"""The command line: `fosmc-sitl --help` documents every option with its default; bad values
are refused with a message saying what is accepted."""
import subprocess
import sys

import pytest

from conftest import ROOT, free_instance


def run(*args):
    return subprocess.run([sys.executable, "-m", "vehicle", *args], cwd=ROOT, timeout=60,
                          capture_output=True, text=True)


def test_help_documents_options_and_px4_defaults():
    out = run("--help")
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    for needle in ["--instance", "--speedup", "'max'", "--alpha", "(default: 0.6)", "--home",
                   "47.397742,8.545594,488.0", "18570+N", "14580+N", "14540+N",
                   "127.0.0.1:14550", "--log-dir", "--param", "--duration"]:
        assert needle in text, needle


@pytest.mark.parametrize("args,message", [
    (("--speedup", "fast"), "neither a number nor 'max'"),
    (("--home", "1,2"), "LAT,LON,ALT"),
    (("--gcs-remote", "here"), "HOST:PORT"),
    (("--instance", "10000"), "0..9999"),
    (("--count", "0"), "--count 0"),
    (("--alpha", "0", "--duration", "0.1"), "alpha"),
    (("--param", "NOPE=1", "--duration", "0.1"), "no such parameter"),
])
def test_bad_arguments_are_refused_with_a_reason(args, message):
    out = run("--instance", str(free_instance()), "--gcs-remote", "off", "--api-remote", "off",
              *args)
    assert out.returncode == 2
    assert message in out.stderr
