"""The launcher and the zygote: the parent of every sandboxed student process.

``python -m grader.sandbox.zygote CONFIG_JSON`` is started by the grader
(:mod:`grader.sandbox.host`) with a control socket on ``control_fd``:

1. The *launcher* drops to an unprivileged uid when it runs as root, then
   enters new user, mount, network, IPC, UTS and PID namespaces.
2. Its child, the *zygote*, is PID 1 of the new PID namespace. It builds a
   new root filesystem holding only what Python needs (system directories and
   the Python installation, read-only), pivots into it, imports the heavy
   modules once (numpy, torch, gymnasium, IPython) and waits for requests.
3. For each submission the zygote forks a *child* that enters a further user,
   mount and PID namespace with fresh private ``/work``, ``/tmp`` and
   ``/dev/shm``; its child is that namespace's *init*, which forks the
   *worker* (:mod:`grader.inside.shell`) and reaps orphans. When the worker ends,
   init exits and the kernel kills every process left in the namespace.

Nothing from the course (hidden checks, references, other submissions, the
gradebook, the output folder) is ever mounted into the new root: the student
process cannot open what does not exist in its filesystem.
"""

from __future__ import annotations

import gc
import json
import os
import resource
import select
import signal
import socket
import sys
import tempfile
from typing import Any

from grader.sandbox import linux
from grader.sandbox.control import recv_message, send_message

# Empty mount points for the sandbox's new root, inside its own mount namespace.
ROOT_CANDIDATES = ("/mnt", "/media", "/srv", "/run", "/var/empty", "/opt", "/home", "/tmp")  # noqa: S108
DEVICES = ("null", "zero", "full", "random", "urandom")
TOP_LEVEL_LINKS = ("bin", "sbin", "lib", "lib32", "lib64", "libx32")


# --------------------------------------------------------------------- namespaces and mounts


def enter_namespaces(cfg: dict[str, Any]) -> None:
    """Build the private root, then enter namespaces owned by an unprivileged uid.

    As root the filesystem is built first (root can reach every bind source)
    and root is dropped afterwards; as an ordinary user the user namespace comes
    first, since it is what grants the right to mount.
    """
    all_ns = (linux.CLONE_NEWUSER | linux.CLONE_NEWNS | linux.CLONE_NEWNET | linux.CLONE_NEWIPC
              | linux.CLONE_NEWUTS | linux.CLONE_NEWPID)
    if os.geteuid() != 0:
        outer_uid, outer_gid = os.getuid(), os.getgid()
        linux.unshare(all_ns)
        linux.write_id_maps("self", 0, outer_uid, 0, outer_gid)
        build_root(cfg["binds"], [cfg["workdir"], cfg["tmpdir"]])
        return
    linux.unshare(linux.CLONE_NEWNS)
    build_root(cfg["binds"], [cfg["workdir"], cfg["tmpdir"]])
    uid, gid = cfg["sandbox_uid"], cfg["sandbox_gid"]
    os.setgroups([])
    os.setresgid(gid, gid, gid)
    os.setresuid(uid, uid, uid)
    # Changing uid clears the dumpable flag, which makes /proc/self root-owned.
    linux.prctl(linux.PR_SET_DUMPABLE, 1)
    linux.unshare(all_ns)
    linux.write_id_maps("self", 0, uid, 0, gid)


def _mount_flags_of(path: str) -> int:
    """Flags a read-only remount must keep (the kernel refuses to clear locked ones)."""
    st = os.statvfs(path)
    flags = 0
    for st_flag, ms_flag in ((os.ST_NOSUID, linux.MS_NOSUID), (os.ST_NODEV, linux.MS_NODEV),
                             (os.ST_NOEXEC, linux.MS_NOEXEC)):
        if st.f_flag & st_flag:
            flags |= ms_flag
    for st_flag, ms_flag in ((getattr(os, "ST_NOATIME", 1024), 1024), (getattr(os, "ST_NODIRATIME", 2048), 2048),
                             (getattr(os, "ST_RELATIME", 4096), 1 << 21)):
        if st.f_flag & st_flag:
            flags |= ms_flag
    return flags


def bind_readonly(src: str, dst: str) -> None:
    """Bind ``src`` at ``dst`` read-only, keeping the source's locked flags."""
    if os.path.isdir(src):
        os.makedirs(dst, exist_ok=True)
    else:
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        if not os.path.exists(dst):
            with open(dst, "w"):
                pass
    try:
        linux.mount(src, dst, None, linux.MS_BIND)
    except OSError:
        # A directory with locked submounts can only be bound with them.
        linux.mount(src, dst, None, linux.MS_BIND | linux.MS_REC)
    keep = _mount_flags_of(src) | linux.MS_NOSUID
    linux.mount(None, dst, None, linux.MS_REMOUNT | linux.MS_BIND | linux.MS_RDONLY | keep)


def _choose_root_mountpoint(binds: list[str]) -> str:
    for cand in ROOT_CANDIDATES:
        if not os.path.isdir(cand) or os.path.islink(cand):
            continue
        if any(b == cand or b.startswith(cand + "/") or cand.startswith(b + "/") for b in binds):
            continue
        return cand
    raise OSError("no directory to build the sandbox root on")


def build_root(binds: list[str], private_dirs: list[str]) -> None:
    """Build the sandbox's root filesystem and pivot into it (launcher, before imports)."""
    linux.mount(None, "/", None, linux.MS_REC | linux.MS_PRIVATE)
    root = _choose_root_mountpoint(binds)
    linux.mount("tmpfs", root, "tmpfs", linux.MS_NOSUID | linux.MS_NODEV, "size=8m,mode=0755")
    for name in TOP_LEVEL_LINKS:
        host = "/" + name
        if os.path.islink(host):
            os.symlink(os.readlink(host), os.path.join(root, name))
    for src in binds:
        if os.path.islink(src) and os.path.dirname(src) == "/":
            continue
        if os.path.exists(src):
            bind_readonly(src, root + src)
    dev = os.path.join(root, "dev")
    os.makedirs(dev)
    linux.mount("tmpfs", dev, "tmpfs", linux.MS_NOSUID | linux.MS_NOEXEC, "size=64k,mode=0755")
    for name in DEVICES:
        target = os.path.join(dev, name)
        with open(target, "w"):
            pass
        linux.mount("/dev/" + name, target, None, linux.MS_BIND)
    for name, dest in (("fd", "/proc/self/fd"), ("stdin", "/proc/self/fd/0"),
                       ("stdout", "/proc/self/fd/1"), ("stderr", "/proc/self/fd/2")):
        os.symlink(dest, os.path.join(dev, name))
    os.makedirs(os.path.join(dev, "shm"))
    os.makedirs(os.path.join(root, "proc"), exist_ok=True)
    for path in private_dirs:
        os.makedirs(root + path, exist_ok=True)
    # The host's /proc stays mounted (and is covered by the zygote's own /proc):
    # the kernel lets a namespace mount a new proc only where one is fully visible.
    linux.mount("/proc", os.path.join(root, "proc"), None, linux.MS_BIND | linux.MS_REC)
    os.chdir(root)
    os.mkdir(".oldroot")
    linux.pivot_root(".", ".oldroot")
    os.chdir("/")
    linux.umount2("/.oldroot", linux.MNT_DETACH)
    os.rmdir("/.oldroot")
    linux.mount(None, "/", None, linux.MS_REMOUNT | linux.MS_BIND | linux.MS_RDONLY | linux.MS_NOSUID
                | linux.MS_NODEV)


# --------------------------------------------------------------------- per-submission processes


def _vm_size() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _set_limits(limits: dict[str, Any]) -> None:
    memory = int(limits["memory_bytes"])
    resource.setrlimit(resource.RLIMIT_AS, (_vm_size() + memory,) * 2)
    cpu = int(limits["cpu_time_s"])
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 5))
    fsize = int(limits["max_file_bytes"])
    resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_NOFILE, (512, 512))
    nproc = int(limits["max_processes"])
    resource.setrlimit(resource.RLIMIT_NPROC, (nproc, nproc))


def _report_crash(fd: int) -> None:
    import traceback
    try:
        os.write(fd, ("sandbox setup failed:\n" + traceback.format_exc()).encode())
    except OSError:
        pass


def _exit_code(status: int) -> int:
    code = os.waitstatus_to_exitcode(status)
    return code if code >= 0 else 128 - code


def _worker_main(cfg: dict[str, Any], spawn: dict[str, Any], chan_fd: int, out_fd: int, workdir: str) -> None:
    linux.set_parent_death_signal(signal.SIGKILL)
    os.setsid()
    devnull = os.open("/dev/null", os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(out_fd, 1)
    os.dup2(out_fd, 2)
    if chan_fd != 3:
        os.dup2(chan_fd, 3)
        chan_fd = 3
    os.closerange(4, 65536)
    os.chdir(workdir)
    os.environ.clear()
    os.environ.update(spawn["env"])
    os.environ["HOME"] = workdir
    os.environ["TMPDIR"] = cfg["tmpdir"] if cfg["isolation"] == "namespaces" else workdir
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGPIPE, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    _set_limits(spawn["limits"])
    if cfg["isolation"] == "namespaces":
        linux.drop_all_capabilities()
    linux.set_no_new_privs()
    sys.stdout = open(1, "w", closefd=False)
    sys.stderr = open(2, "w", closefd=False)
    from grader.inside.shell import run_worker
    run_worker(chan_fd, int(spawn["limits"]["max_output_bytes"]))


def _init_main(cfg: dict[str, Any], spawn: dict[str, Any], chan_fd: int, out_fd: int, workdir: str) -> None:
    """PID 1 of the submission's namespace: start the worker, reap, exit with its status."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    if cfg["isolation"] == "namespaces":
        linux.mount("proc", "/proc", "proc", linux.MS_NOSUID | linux.MS_NODEV | linux.MS_NOEXEC)
    pid = os.fork()
    if pid == 0:
        try:
            _worker_main(cfg, spawn, chan_fd, out_fd, workdir)
        except BaseException:
            _report_crash(2)
            os._exit(72)
        finally:
            os._exit(0)
    os.close(chan_fd)
    os.close(out_fd)
    while True:
        try:
            child, status = os.wait()
        except ChildProcessError:
            os._exit(0)
        if child == pid:
            os._exit(_exit_code(status))


def _child_main(cfg: dict[str, Any], spawn: dict[str, Any], chan_fd: int, out_fd: int) -> None:
    """Forked from the zygote for one submission: private namespaces and directories."""
    limits = spawn["limits"]
    if cfg["isolation"] == "namespaces":
        linux.unshare(linux.CLONE_NEWUSER | linux.CLONE_NEWNS | linux.CLONE_NEWPID | linux.CLONE_NEWIPC)
        linux.write_id_maps("self", 0, 0, 0, 0)
        size = f"size={int(limits['disk_bytes'])},mode=0700"
        for path in (cfg["workdir"], cfg["tmpdir"], "/dev/shm"):  # noqa: S108 - the sandbox's own, being emptied
            linux.mount("tmpfs", path, "tmpfs", linux.MS_NOSUID | linux.MS_NODEV, size)
        workdir = cfg["workdir"]
    else:
        workdir = spawn["workdir"]
    pid = os.fork()
    if pid == 0:
        try:
            _init_main(cfg, spawn, chan_fd, out_fd, workdir)
        finally:
            os._exit(70)
    os.close(chan_fd)
    os.close(out_fd)
    _, status = os.waitpid(pid, 0)
    os._exit(_exit_code(status))


# --------------------------------------------------------------------- zygote loop


def _preload(modules: list[str]) -> dict[str, str]:
    loaded = {}
    for name in modules:
        try:
            mod = __import__(name)
            loaded[name] = getattr(mod, "__version__", "")
        except Exception as exc:
            loaded[name] = f"failed: {type(exc).__name__}: {exc}"
    if "numpy" in sys.modules:
        # numpy imports numpy.random on first use (16 ms), and every sandbox seeds it before any cell runs.
        import numpy.random  # noqa: F401
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
        torch.set_num_interop_threads(1)
        # torch imports the machinery of its optimisers and autograd on first use, a second or more: do it once
        # here, so that every sandbox forked from this process starts warm.
        try:
            # Half-done, this warm-up would leave torch half-imported in every sandbox: only with a writable
            # temporary folder (which torch's optimisers need).
            handle, probe = tempfile.mkstemp()
            os.close(handle)
            os.unlink(probe)
            layer = torch.nn.Linear(4, 2)
            layer(torch.zeros(3, 4)).sum().backward()
            torch.optim.Adam(layer.parameters(), lr=0.01).step()
            loaded["torch warm-up"] = "done"
        except Exception as exc:
            loaded["torch warm-up"] = f"failed: {type(exc).__name__}: {exc}"
    if "gymnasium" in sys.modules:
        # The student side plays the grader's trainings ahead in its own copy of the environments
        # (grader.checks.rl.replay): their modules, 0.1 s of imports, once here, not in every sandbox.
        try:
            # What grader.inside.rl_side (sent as text, run as a harness) imports when a protocol starts.
            import grader.envs.lockstep  # needs gymnasium
            import grader.envs.streams  # noqa: F401
        except Exception as exc:  # report, do not die
            loaded["training helpers"] = f"failed: {type(exc).__name__}: {exc}"
    from grader.inside.shell import warm_up
    warm_up()
    return loaded


def zygote_main(cfg: dict[str, Any], control: socket.socket) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    info: dict[str, Any] = {"op": "ready", "isolation": cfg["isolation"], "uid": os.getuid()}
    if cfg["isolation"] == "namespaces":
        linux.mount("proc", "/proc", "proc", linux.MS_NOSUID | linux.MS_NODEV | linux.MS_NOEXEC)
        # A small private /tmp of the zygote's own, for what the warm-up writes: the IPython shell made once
        # here (grader.inside.shell.warm_up) wants a profile folder, torch's optimisers a temporary folder. Each
        # submission mounts a fresh /tmp over it, so nothing written here is ever seen by a submission.
        linux.mount("tmpfs", cfg["tmpdir"], "tmpfs", linux.MS_NOSUID | linux.MS_NODEV, "size=16m,mode=0700")
        os.environ["IPYTHONDIR"] = os.path.join(cfg["tmpdir"], ".ipython")
        # The temporary folder is not always /tmp (a course under /tmp takes that name): say where it is.
        os.environ["TMPDIR"] = cfg["tmpdir"]
        tempfile.tempdir = cfg["tmpdir"]
    info["preloaded"] = _preload(cfg["preload"])
    # Objects made so far stay shared with every sandbox: frozen, the collector in a sandbox never walks
    # them, so it does not write to (and copy) their pages.
    gc.collect()
    gc.freeze()
    send_message(control, info)
    children: dict[int, str] = {}
    # Wake up as soon as a child exits (SIGCHLD through a self-pipe), not on a polling tick.
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    os.set_blocking(wake_r, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.set_wakeup_fd(wake_w)
    watched: list[socket.socket | int] = [control, wake_r]
    while True:
        ready, _, _ = select.select(watched, [], [], 1.0)
        if wake_r in ready:
            try:
                os.read(wake_r, 4096)
            except BlockingIOError:
                pass
        ready = [r for r in ready if r is control]
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            sid = children.pop(pid, None)
            if sid is not None:
                send_message(control, {"op": "exited", "id": sid, "code": _exit_code(status)})
        if not ready:
            continue
        message, fds = recv_message(control)
        if message is None:  # the grader closed the socket
            os._exit(0)
        if message.get("op") != "spawn" or len(fds) != 2:
            for fd in fds:
                os.close(fd)
            send_message(control, {"op": "error", "id": message.get("id"), "error": "bad spawn request"})
            continue
        chan_fd, out_fd = fds
        pid = os.fork()
        if pid == 0:
            try:
                control.close()
                signal.set_wakeup_fd(-1)
                os.close(wake_r)
                os.close(wake_w)
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                _child_main(cfg, message, chan_fd, out_fd)
            except BaseException:
                _report_crash(out_fd)
            finally:
                os._exit(71)
        os.close(chan_fd)
        os.close(out_fd)
        children[pid] = message["id"]
        send_message(control, {"op": "spawned", "id": message["id"]})


def main(argv: list[str]) -> None:
    cfg = json.loads(argv[1])
    control = socket.socket(fileno=cfg["control_fd"])
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    linux.set_parent_death_signal(signal.SIGKILL)
    if cfg["isolation"] == "namespaces":
        try:
            enter_namespaces(cfg)
        except OSError as exc:
            send_message(control, {"op": "failed", "error": f"could not create namespaces: {exc}"})
            os._exit(1)
        pid = os.fork()
        if pid:
            control.close()
            _, status = os.waitpid(pid, 0)
            os._exit(_exit_code(status))
        linux.set_parent_death_signal(signal.SIGKILL)
    zygote_main(cfg, control)


if __name__ == "__main__":
    main(sys.argv)
