"""Root may operate any user's robots (docs/operator.md "Root")."""

from __future__ import annotations

import os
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


@pytest.mark.skipif(os.geteuid() == 0, reason="checks what a non-root user is refused")
def test_only_root_may_name_another_user(capsys):
    assert main(["status", "--user", str(NOBODY)]) == 2
    assert "only root may operate another user's robots" in capsys.readouterr().err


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
