"""Quota windows, the TOML server config and the bind check, without sockets."""
from __future__ import annotations

from pathlib import Path

import pytest

from cw_client.shared.errors import InvalidArgument, ResourceExhausted
from cw_server.service.auth import is_loopback
from cw_server.service.config import ServerConfig, SettingError, load_config
from cw_server.service.quotas import DAY_S, Quota, Quotas


class Clock:
    def __init__(self) -> None:
        self.now = 1_000_000.0

    def __call__(self) -> float:
        return self.now


def test_a_daily_submission_quota_frees_when_the_oldest_leaves_the_window():
    clock = Clock()
    quotas = Quotas(Quota(submissions_per_task_per_day=2), {}, clock=clock)
    quotas.record_submission("a", "t")
    clock.now += 100
    quotas.record_submission("a", "t")
    quotas.check_submission("a", "other-task")  # per task
    quotas.check_submission("b", "t")  # per user
    with pytest.raises(ResourceExhausted) as refused:
        quotas.check_submission("a", "t")
    assert refused.value.retryable and refused.value.retry_after_s == pytest.approx(DAY_S - 100)
    clock.now += DAY_S - 100
    quotas.check_submission("a", "t")  # the first left the window


def test_a_charged_submission_counts_at_once_and_a_refund_takes_it_back():
    """Submissions waiting for the validator count against both quotas before their jobs exist."""
    quotas = Quotas(Quota(submissions_per_task_per_day=2, queued_jobs=3), {}, clock=Clock())
    first, second = quotas.charge_submission("a", "t", 0), quotas.charge_submission("a", "t", 0)
    with pytest.raises(ResourceExhausted, match="2 submissions"):
        quotas.charge_submission("a", "t", 0)
    with pytest.raises(ResourceExhausted, match="3 unfinished jobs"):  # 2 charged + 1 the queue counts
        quotas.check_jobs("a", 1)
    quotas.refund(first)  # its checkpoint was refused: no job, no submission
    third = quotas.charge_submission("a", "t", 0)
    quotas.settle(second)  # its job is queued: the queue's count takes over (1 here)
    quotas.settle(third)
    quotas.check_jobs("a", 2)
    with pytest.raises(ResourceExhausted):
        quotas.charge_submission("a", "t", 2)


def test_upload_bytes_free_as_soon_as_enough_have_left_the_window():
    clock = Clock()
    quotas = Quotas(Quota(upload_bytes_per_day=1000), {"big": Quota(upload_bytes_per_day=10**6)}, clock=clock)
    for amount in (400, 400):
        quotas.check_upload("a", amount)
        quotas.record_upload("a", amount)
        clock.now += 10
    with pytest.raises(ResourceExhausted) as refused:
        quotas.check_upload("a", 300)
    assert refused.value.retry_after_s == pytest.approx(DAY_S - 20)  # the first 400 must go
    with pytest.raises(InvalidArgument):
        quotas.check_upload("a", 1001)  # never fits: not retryable
    quotas.check_upload("big", 5000)


def test_the_config_file_sets_limits_quotas_and_admins_and_refuses_typos(tmp_path):
    path = tmp_path / "server.toml"
    path.write_text('admins = ["root"]\n[limits]\nmax_seeds = 3\n[quotas]\nsessions = 2\n'
                    '[user_quotas.alice]\nqueued_jobs = 5\n')
    config = load_config(path, {"auth_dir": tmp_path})
    assert config.limits.max_seeds == 3 and config.admins == {"root"}
    assert config.user_quotas["alice"] == Quota(sessions=2, queued_jobs=5)  # the rest from [quotas]
    assert config.session_limit("alice") == 2 and config.session_limit("bob") == 2
    for bad, setting in (('[quotas]\nsesions = 2\n', "quotas"), ('[limits]\nmax_seeds = 0\n', "limits"),
                         ('admin = ["x"]\n', "admin"), ('admins = "x"\n', "admins"),
                         ('[quotas]\nsessions = -1\n', "quotas"), ('[user_quotas.bob]\njobs = 1\n', "user_quotas")):
        path.write_text(bad)
        with pytest.raises(SettingError) as refused:
            load_config(path)
        assert refused.value.setting == setting and str(refused.value).startswith(f"{path}: {setting} ")


def test_without_a_quota_a_user_gets_half_the_slots_under_auth():
    assert ServerConfig(max_sessions=16, auth_dir=None).session_limit(None) == 16
    assert ServerConfig(max_sessions=16, auth_dir=Path("keys")).session_limit("alice") == 8
    assert ServerConfig(max_sessions=1, auth_dir=Path("keys")).session_limit("alice") == 1


@pytest.mark.parametrize("address, local", [
    ("tcp://127.0.0.1:5555", True), ("tcp://localhost:5555", True), ("tcp://[::1]:5555", True),
    ("ipc:///tmp/cw", True), ("tcp://0.0.0.0:5555", False), ("tcp://*:5555", False),
    ("tcp://eth0:5555", False), ("tcp://192.168.1.4:5555", False), ("tcp://[::]:5555", False),
])
def test_which_binds_count_as_loopback(address, local):
    assert is_loopback(address) is local
