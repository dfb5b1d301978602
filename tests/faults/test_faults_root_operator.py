"""Root may operate any user's robots (docs/operator.md "Root")."""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import pytest

from beambots import operator
from beambots.cli import main
from beambots.operator import OperatorError

NOBODY = 65534


def test_user_option_names_that_users_folder(capsys):
    assert operator.runtime_dir(NOBODY) in (Path(f"/run/user/{NOBODY}/beambots"), Path(f"/tmp/beambots-{NOBODY}"))
    assert operator.runtime_dir(os.geteuid()) == operator.runtime_dir()
    assert main(["status", "--user", "no-such-user-here"]) == 2
    assert "no such user" in capsys.readouterr().err


def _status_as_nobody(args: list[str]) -> tuple[int, str]:
    """Fork; the child drops to uid 65534 and runs ``beambots status``; (code, stderr)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: already-imported code only, then _exit (never back into pytest)
        os.close(r)
        code = 99
        try:
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            sys.stderr = captured = io.StringIO()  # pytest's capture owns the real one
            code = main(args)
            os.write(w, captured.getvalue().encode())
        except BaseException as exc:  # say what went wrong instead of returning nothing
            os.write(w, f"child error: {exc!r}".encode())
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        err = f.read().decode()
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), err


def test_only_root_may_name_another_user(capsys):
    # As root (CI), the refusal is checked in a child that dropped to uid 65534.
    if os.geteuid() == 0:
        code, err = _status_as_nobody(["status", "--user", "0"])
    else:
        code, err = main(["status", "--user", str(NOBODY)]), capsys.readouterr().err
    assert code == 2, err
    assert "only root may operate another user's robots" in err


@pytest.mark.skipif(os.geteuid() != 0, reason="root's view of another user's folder (CI runs as root)")
def test_root_trusts_another_users_private_folder_but_a_robot_does_not(tmp_path):
    folder = tmp_path / "theirs"
    folder.mkdir(mode=0o700)
    os.chmod(folder, 0o700)
    os.chown(folder, NOBODY, NOBODY)
    assert operator.check_runtime_dir(folder, create=False) == folder  # root, as a client
    assert operator.find_sockets(folder) == []
    with pytest.raises(OperatorError, match="owned by uid 65534"):
        operator.check_runtime_dir(folder, create=True)  # a robot serves only from its own folder
    os.chmod(folder, 0o755)
    with pytest.raises(OperatorError, match="mode 0755"):
        operator.check_runtime_dir(folder, create=False)  # still private, or refused
