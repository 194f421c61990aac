"""Generate, cache and register the ``ffb`` MAVLink 2 dialect module.

pymavlink looks dialects up as ``pymavlink.dialects.v20.<name>``. The module
generated here from ``ffb.xml`` is registered under that name, so
``mavutil.mavlink_connection(..., dialect="ffb")`` works like for any dialect
shipped with pymavlink.
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import ipaddress
import logging
import marshal
import os
import shutil
import socket
import sys
import tempfile
import threading
from contextlib import redirect_stdout
from pathlib import Path
from types import CodeType, ModuleType
from typing import Any

DIALECT_NAME = "ffb"
XML_PATH = Path(__file__).with_name("ffb.xml")
_MODULE_NAME = f"pymavlink.dialects.v20.{DIALECT_NAME}"
_LOCK = threading.Lock()
_log = logging.getLogger(__name__)


def _cache_dir() -> Path:
    """Where the generated module lives: ``$FFB_CACHE_DIR`` or ``~/.cache/ffb``."""
    root = os.environ.get("FFB_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "ffb"
    )
    return Path(root) / "mavlink"


def _pymavlink_xml_dir() -> Path:
    import pymavlink.dialects.v20 as v20

    return Path(v20.__file__).parent


def _generate(target: Path) -> None:
    """Run mavgen on ffb.xml (with pymavlink's common.xml beside it) into ``target``."""
    from pymavlink.generator import mavgen, mavparse

    with tempfile.TemporaryDirectory(prefix="ffb-mavgen-") as tmp:
        tmp_path = Path(tmp)
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            src = _pymavlink_xml_dir() / name
            if src.exists():
                shutil.copy(src, tmp_path / name)
        xml = tmp_path / XML_PATH.name
        shutil.copy(XML_PATH, xml)
        out = tmp_path / f"{DIALECT_NAME}.py"
        opts = mavgen.Opts(str(out), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3")
        with redirect_stdout(io.StringIO()) as captured:
            ok = mavgen.mavgen(opts, [str(xml)])
        if not ok or not out.exists():
            raise RuntimeError(f"mavgen failed on {XML_PATH}: {captured.getvalue()[-2000:]}")
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, partial = tempfile.mkstemp(dir=target.parent, suffix=".partial")
        os.close(fd)
        shutil.copy(out, partial)
        os.replace(partial, target)  # atomic: concurrent processes never see half a file


def xml_digest() -> str:
    """SHA-256 of the dialect XML and pymavlink's version: the cache key."""
    import pymavlink

    h = hashlib.sha256(XML_PATH.read_bytes())
    h.update(str(getattr(pymavlink, "__version__", "")).encode())
    common = _pymavlink_xml_dir() / "common.xml"
    h.update(common.read_bytes())
    return h.hexdigest()[:16]


def _compiled(path: Path) -> CodeType:
    """The code object of the generated module, cached beside it as marshalled bytecode.

    Compiling the 1.8 MB module takes about 0.7 s, paid by every process that
    speaks the dialect (each plant and companion of a campaign run); Python's own
    ``__pycache__`` is not written under ``PYTHONDONTWRITEBYTECODE``, so the
    cache is kept here, keyed by the interpreter's cache tag.
    """
    cached = path.with_name(f"{path.stem}.{sys.implementation.cache_tag}.code")
    try:
        code = marshal.loads(cached.read_bytes())
        if isinstance(code, CodeType):
            return code
    except (OSError, EOFError, ValueError, TypeError):
        pass
    code = compile(path.read_bytes(), str(path), "exec")
    try:
        fd, partial = tempfile.mkstemp(dir=path.parent, suffix=".partial")
        with os.fdopen(fd, "wb") as fh:
            fh.write(marshal.dumps(code))
        os.replace(partial, cached)  # atomic, as for the module itself
    except OSError as exc:  # a read-only cache still works, only slower
        _log.debug("cannot cache the dialect's bytecode: %s", exc)
    return code


def load_dialect() -> ModuleType:
    """Return the generated ``ffb`` dialect module, generating it if needed.

    Also sets ``MAVLINK20=1`` (this project speaks MAVLink 2 only) and registers
    the module as ``pymavlink.dialects.v20.ffb``.
    """
    with _LOCK:
        existing = sys.modules.get(_MODULE_NAME)
        if existing is not None:
            return existing
        os.environ["MAVLINK20"] = "1"
        path = _cache_dir() / f"{DIALECT_NAME}_{xml_digest()}.py"
        if not path.exists():
            _log.info("generating MAVLink dialect %s from %s", path, XML_PATH)
            _generate(path)
        spec = importlib.util.spec_from_file_location(_MODULE_NAME, path)
        if spec is None or spec.loader is None:  # pragma: no cover - importlib contract
            raise RuntimeError(f"cannot import generated dialect {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[_MODULE_NAME] = module
        try:
            exec(_compiled(path), module.__dict__)  # noqa: S102 - our own generated module
        except Exception:
            del sys.modules[_MODULE_NAME]
            raise
        import pymavlink.dialects.v20 as v20

        setattr(v20, DIALECT_NAME, module)
        return module


def connect(connection: str, source_system: int, source_component: int, **kwargs: Any):
    """Open a pymavlink connection speaking the ``ffb`` dialect (MAVLink 2).

    ``connection`` is any pymavlink connection string (``udpin:127.0.0.1:14560``,
    ``udpout:127.0.0.1:14560``, ``tcp:127.0.0.1:5760``, ``/dev/ttyACM0``...),
    or an end of an in-process pipe (``memin:NAME``, ``memout:NAME``: see
    :mod:`mavlink_defs.memory`). Extra keyword arguments go to
    ``mavutil.mavlink_connection``.
    """
    load_dialect()
    from pymavlink import mavutil

    from mavlink_defs import memory

    if memory.is_memory(connection):
        mavutil.set_dialect(DIALECT_NAME)
        return memory.MemoryConnection(connection, source_system, source_component)

    conn = mavutil.mavlink_connection(
        connection,
        source_system=source_system,
        source_component=source_component,
        dialect=DIALECT_NAME,
        **kwargs,
    )
    _bind_loopback_udpout(conn)
    return conn


def _bind_loopback_udpout(conn: Any) -> None:
    """A ``udpout`` connection to a loopback address gets its local end on 127.0.0.1.

    pymavlink leaves a ``udpout`` socket unbound, so its first send binds it to every
    interface (``0.0.0.0``, an ephemeral port), where anything that reaches the machine
    could write to it. The answers to a loopback peer come from loopback: bound to
    127.0.0.1 (an ephemeral port) the socket hears those only.
    """
    from pymavlink import mavutil

    if not isinstance(conn, mavutil.mavudp) or conn.udp_server or conn.broadcast:
        return
    host = conn.destination_addr[0]
    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return
    if loopback and conn.port.getsockname()[1] == 0:
        conn.port.bind(("127.0.0.1", 0))
