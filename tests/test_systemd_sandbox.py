"""Does the app's software stack run inside companion.service's sandbox?

systemd is not PID 1 on a development machine or in CI, so the unit cannot simply be
started. These tests rebuild the parts of its sandbox that could break CPython or a
library, and run a probe of the stack (imports, numpy/BLAS threads, pydantic-core, ctypes
callbacks, asyncio UDP on localhost, netlink, python-can, mlockall, the timerfd
scheduler sending WATCHDOG=1 through companion.runtime.sd_notify) inside them:

* MemoryDenyWriteExecute=yes, twice: as systemd 252 (Raspberry Pi OS bookworm) does it, a
  seccomp filter (mmap with PROT_WRITE|PROT_EXEC, mprotect/pkey_mprotect with PROT_EXEC,
  shmat with SHM_EXEC refused; systemd.exec(5)), built with libseccomp from a small C
  program; and as the kernel's own prctl(PR_SET_MDWE) (Linux >= 6.3; later systemd
  versions use it), which needs no compiler.
* SystemCallFilter=@system-service ~@privileged @resources with SystemCallErrorNumber=EPERM:
  the same C program loads an allow-list built from `systemd-analyze syscall-filter`.
* ProtectProc=invisible, ProcSubset=pid: a private procfs mounted with those options
  (needs root and unshare).

Each part is skipped, with the reason, where its tool is missing. What this does not
cover: the aarch64 build of the same wheels on the Pi, RestrictAddressFamilies= and AF_CAN
(no CAN in a development kernel), and the app's own code paths beyond imports.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = r"""
import asyncio, ctypes, ctypes.util, json, mmap, os, socket, threading
results = {}
def check(name, fn):
    try:
        results[name] = ["ok", repr(fn())]
    except Exception as exc:
        results[name] = ["fail", f"{type(exc).__name__}: {exc}"]

def wx_mmap():
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC).close()
check("wx_mmap", wx_mmap)

def imports():
    import numpy, yaml, pydantic, can, cantools, mcap
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common, ardupilotmega
    import can.interfaces.socketcan, can.interfaces.virtual
    import companion.runtime.sd_notify, companion.runtime.scheduler
    return numpy.__version__
check("imports", imports)

def numpy_blas():
    import numpy as np
    a = np.random.default_rng(0).standard_normal((300, 300))
    return float(np.linalg.norm(np.linalg.inv(a @ a.T + np.eye(300)) @ a))
check("numpy_blas", numpy_blas)

def pydantic_core():
    import pydantic
    class M(pydantic.BaseModel):
        x: float
    return M(x="1.5").x
check("pydantic_core", pydantic_core)

def ctypes_callback():
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    arr = (ctypes.c_int * 3)(3, 1, 2)
    cmp = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))
    libc.qsort(arr, 3, ctypes.sizeof(ctypes.c_int), cmp(lambda a, b: a[0] - b[0]))
    assert list(arr) == [1, 2, 3]
check("ctypes_callback", ctypes_callback)

def mavlink():
    from pymavlink.dialects.v20 import common as m
    mav = m.MAVLink(None, srcSystem=1, srcComponent=191)
    buf = mav.heartbeat_encode(18, 8, 0, 0, 0).pack(mav)
    assert len(m.MAVLink(None).parse_buffer(buf)) == 1
check("pymavlink", mavlink)

def udp_localhost():
    async def main():
        loop = asyncio.get_running_loop()
        got = loop.create_future()
        class P(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                if not got.done():
                    got.set_result(data)
        transport, _ = await loop.create_datagram_endpoint(P, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"hb", ("127.0.0.1", port))
        data = await asyncio.wait_for(got, 2)
        transport.close()
        return data
    assert asyncio.run(main()) == b"hb"
check("asyncio_udp_localhost", udp_localhost)

def netlink():
    socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, 0).close()
    return socket.if_nametoindex("lo")
check("netlink", netlink)

def python_can():
    import can
    with can.Bus(interface="virtual", channel="p") as a, can.Bus(interface="virtual", channel="p") as b:
        a.send(can.Message(arbitration_id=1, data=b"\x01"))
        assert b.recv(1).data == b"\x01"
check("python_can_virtual", python_can)

def thread():
    out = []
    t = threading.Thread(target=lambda: out.append(os.sched_getaffinity(0)))
    t.start(); t.join()
    assert out
check("thread", thread)

def mlockall():
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
        raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
    libc.munlockall()
check("mlockall", mlockall)

def scheduler_and_watchdog():
    from companion.runtime.scheduler import Scheduler, timerfd_available
    from companion.runtime.sd_notify import Notifier
    assert timerfd_available(), "timerfd via ctypes unavailable"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sd:
        sd.bind("\0companion-probe-" + str(os.getpid()))
        notifier = Notifier("\0companion-probe-" + str(os.getpid()), watchdog_usec=20_000)
        ticks = []
        async def main():
            stop = asyncio.Event()
            sched = Scheduler()
            def step(t):
                ticks.append(t)
                notifier.watchdog()
                if len(ticks) >= 50:
                    stop.set()
            sched.add_loop("arm", 500.0, step)
            await asyncio.wait_for(sched.run(stop), 5)
        asyncio.run(main())
        # Nobody drains this socket (systemd would): past the kernel's datagram queue
        # length the sends fail, non-blocking and counted.
        assert sd.recv(64) == b"WATCHDOG=1"
        assert notifier.messages_sent + notifier.send_errors == len(ticks)
    return len(ticks)
check("scheduler_timerfd_watchdog", scheduler_and_watchdog)

def raise_to_fifo():
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
check("raise_to_fifo", raise_to_fifo)
print(json.dumps(results))
"""

# Must work inside the sandbox.
STACK = [
    "imports",
    "numpy_blas",
    "pydantic_core",
    "ctypes_callback",
    "pymavlink",
    "asyncio_udp_localhost",
    "netlink",
    "python_can_virtual",
    "thread",
    "mlockall",
    "scheduler_timerfd_watchdog",
]

SANDBOX_C = r"""
#include <errno.h>
#include <seccomp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/shm.h>
#include <unistd.h>

static void die(const char *what, int r) { fprintf(stderr, "%s: %s\n", what, strerror(-r)); exit(2); }

/* sandbox [--allow FILE] CMD...: MemoryDenyWriteExecute= as in systemd 252, optionally an
   allow-list of system calls (one name a line, others fail with EPERM), then exec CMD. */
int main(int argc, char **argv) {
    int i = 1, r;
    const char *allow = NULL;
    if (argc > 2 && strcmp(argv[1], "--allow") == 0) { allow = argv[2]; i = 3; }
    if (i >= argc) { fprintf(stderr, "usage: sandbox [--allow FILE] CMD...\n"); return 2; }
    if (prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) < 0) { perror("PR_SET_NO_NEW_PRIVS"); return 2; }
    scmp_filter_ctx m = seccomp_init(SCMP_ACT_ALLOW);
    const int wx = PROT_EXEC | PROT_WRITE;
    if ((r = seccomp_rule_add(m, SCMP_ACT_ERRNO(EPERM), SCMP_SYS(mmap), 1,
             SCMP_A2(SCMP_CMP_MASKED_EQ, wx, wx))) < 0) die("mmap", r);
    if ((r = seccomp_rule_add(m, SCMP_ACT_ERRNO(EPERM), SCMP_SYS(mprotect), 1,
             SCMP_A2(SCMP_CMP_MASKED_EQ, PROT_EXEC, PROT_EXEC))) < 0) die("mprotect", r);
    if ((r = seccomp_rule_add(m, SCMP_ACT_ERRNO(EPERM), SCMP_SYS(pkey_mprotect), 1,
             SCMP_A2(SCMP_CMP_MASKED_EQ, PROT_EXEC, PROT_EXEC))) < 0) die("pkey_mprotect", r);
    if ((r = seccomp_rule_add(m, SCMP_ACT_ERRNO(EPERM), SCMP_SYS(shmat), 1,
             SCMP_A2(SCMP_CMP_MASKED_EQ, SHM_EXEC, SHM_EXEC))) < 0) die("shmat", r);
    if ((r = seccomp_load(m)) < 0) die("load MemoryDenyWriteExecute filter", r);
    if (allow) {
        char name[128];
        FILE *f = fopen(allow, "r");
        scmp_filter_ctx a = seccomp_init(SCMP_ACT_ERRNO(EPERM));
        if (!f) { perror(allow); return 2; }
        while (fscanf(f, "%127s", name) == 1) {
            int nr = seccomp_syscall_resolve_name(name);
            if (nr != __NR_SCMP_ERROR) seccomp_rule_add(a, SCMP_ACT_ALLOW, nr, 0);
        }
        fclose(f);
        seccomp_rule_add(a, SCMP_ACT_ALLOW, SCMP_SYS(execve), 0);
        if ((r = seccomp_load(a)) < 0) die("load SystemCallFilter", r);
    }
    execvp(argv[i], argv + i);
    perror("execvp");
    return 127;
}
"""

ANALYZE = shutil.which("systemd-analyze")
CC = shutil.which("cc") or shutil.which("gcc")


def _run_probe(tmp_path: Path, prefix: list[str]) -> dict[str, list[str]]:
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    proc = subprocess.run(
        [*prefix, sys.executable, str(probe)], capture_output=True, text=True, timeout=240, check=False
    )
    assert proc.returncode == 0, f"probe died (rc={proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    results: dict[str, list[str]] = json.loads(proc.stdout.strip().splitlines()[-1])
    return results


def _assert_stack_runs(results: dict[str, list[str]]) -> None:
    failed = {name: results[name][1] for name in STACK if results[name][0] != "ok"}
    assert not failed, f"the app's stack breaks in the sandbox: {failed}"


def _expand(group: str, cache: dict[str, set[str]]) -> set[str]:
    """The system calls of a systemd syscall group, nested groups resolved."""
    if group not in cache:
        assert ANALYZE is not None
        out = subprocess.run(
            [ANALYZE, "syscall-filter", group], capture_output=True, text=True, check=True, timeout=60
        ).stdout
        names: set[str] = set()
        for line in out.splitlines()[1:]:
            item = line.strip()
            if not item or item.startswith("#"):
                continue
            names |= _expand(item, cache) if item.startswith("@") else {item}
        cache[group] = names
    return cache[group]


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if CC is None:
        pytest.skip("no C compiler: seccomp emulation of the unit's sandbox not built")
    out = tmp_path_factory.mktemp("sandbox")
    (out / "sandbox.c").write_text(SANDBOX_C)
    build = subprocess.run(
        [CC, "-O2", "-o", str(out / "sandbox"), str(out / "sandbox.c"), "-lseccomp"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    if build.returncode != 0:
        pytest.skip(f"seccomp emulation of the unit's sandbox not built: {_build_problem(build.stderr)}")
    return out / "sandbox"


def _build_problem(stderr: str) -> str:
    """One line for a failed build: what is missing, not the compiler's output."""
    if "seccomp.h" in stderr or "lseccomp" in stderr:
        return "libseccomp-dev not installed (apt-get install libseccomp-dev)"
    first = next((ln for ln in stderr.splitlines() if "error" in ln), "the C compiler failed")
    return first.strip()[:120]


@pytest.fixture(scope="module")
def allow_list(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if ANALYZE is None:
        pytest.skip("systemd-analyze not installed: syscall groups unknown")
    cache: dict[str, set[str]] = {}
    allowed = _expand("@system-service", cache) - _expand("@privileged", cache) - _expand("@resources", cache)
    path = tmp_path_factory.mktemp("filter") / "allow.txt"
    path.write_text("\n".join(sorted(allowed)) + "\n")
    return path


def test_memory_deny_write_execute_seccomp(sandbox: Path, tmp_path: Path) -> None:
    results = _run_probe(tmp_path, [str(sandbox)])
    assert results["wx_mmap"][0] == "fail", "the sandbox is not active: W+X mmap went through"
    _assert_stack_runs(results)


def test_memory_deny_write_execute_and_syscall_filter(
    sandbox: Path, allow_list: Path, tmp_path: Path
) -> None:
    results = _run_probe(tmp_path, [str(sandbox), "--allow", str(allow_list)])
    assert results["wx_mmap"][0] == "fail"
    _assert_stack_runs(results)
    # sched_setscheduler is in @resources: the process cannot raise itself to real time,
    # which is what RestrictRealtime=yes asks for as well.
    assert results["raise_to_fifo"][0] == "fail" and "Errno 1]" in results["raise_to_fifo"][1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux only")
def test_memory_deny_write_execute_kernel_prctl(tmp_path: Path) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    pr_get_mdwe = 66
    if libc.prctl(pr_get_mdwe, 0, 0, 0, 0) < 0:
        pytest.skip(f"kernel {os.uname().release} has no PR_SET_MDWE (Linux >= 6.3)")
    wrapper = (
        "import ctypes, runpy, sys\n"
        "libc = ctypes.CDLL(None, use_errno=True)\n"
        "assert libc.prctl(65, 1, 0, 0, 0) == 0, ctypes.get_errno()  # PR_SET_MDWE, REFUSE_EXEC_GAIN\n"
        "sys.argv = sys.argv[2:]  # drop this wrapper and the interpreter path _run_probe adds\n"
        "runpy.run_path(sys.argv[0], run_name='__main__')\n"
    )
    (tmp_path / "mdwe.py").write_text(wrapper)
    results = _run_probe(tmp_path, [sys.executable, str(tmp_path / "mdwe.py")])
    assert results["wx_mmap"][0] == "fail"
    _assert_stack_runs(results)


def test_proc_subset_pid(tmp_path: Path) -> None:
    unshare = shutil.which("unshare")
    if os.geteuid() != 0 or unshare is None:
        pytest.skip("needs root and unshare(1) to mount a private procfs with subset=pid")
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    script = (
        "mount -t proc -o subset=pid,hidepid=invisible proc /proc || exit 77; "
        f'exec "{sys.executable}" "{probe}"'
    )
    proc = subprocess.run(
        [unshare, "--mount", "--pid", "--fork", "sh", "-c", script],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    if proc.returncode == 77 or "unshare failed" in proc.stderr:
        pytest.skip(f"cannot mount procfs with subset=pid here: {proc.stderr.strip()[-200:]}")
    assert proc.returncode == 0, proc.stderr
    _assert_stack_runs(json.loads(proc.stdout.strip().splitlines()[-1]))
