"""Where sweeps live: a local (or NFS-mounted) folder, or an S3 bucket, behind one interface.

A sweep folder is a :class:`pathlib.Path` when it is local and a :class:`StorePath` when
it is in an object store. ``StorePath`` has the part of ``Path``'s interface that
aesweep uses (``/``, ``name``, ``parent``, ``exists``, ``is_dir``, ``iterdir``, ``glob``,
``read_text``, ``write_text``, ...) and does all of it through pyarrow's filesystem, the
layer Ray Tune itself writes trials through, so aesweep and Tune see the same files.

Credentials and the endpoint come from the environment only (``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_SESSION_TOKEN``, ``AWS_DEFAULT_REGION``,
``AWS_ENDPOINT_URL`` for an S3-compatible server); aesweep never writes or prints them.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow.fs

from aesweep import failpoints

# Schemes that work end to end (tested against a real S3 server); others are refused.
SUPPORTED_SCHEMES = ("s3",)


class StoreError(ValueError):
    """A storage location that cannot be used (one line, for the CLI)."""


_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://")


def location(value: str, what: str) -> Path | StorePath:
    """A sweep location from the command line: ``s3://bucket/prefix``, ``file://`` or a path.

    Any other scheme is refused rather than taken as a local folder: ``gs://b/res`` as a
    path would put a sweep in ``./gs:/b/res`` on one machine's disk while the user
    believes it is in the object store.
    """
    match = _SCHEME.match(value)
    if match is None:
        return Path(value)
    scheme = match.group(1).lower()
    rest = value[match.end() :]
    if scheme == "file":
        return Path(rest or "/")
    if scheme not in SUPPORTED_SCHEMES:
        raise StoreError(
            f"{what} {value}: {scheme}:// storage is not supported; give s3://BUCKET/PREFIX, "
            "or a local or NFS-mounted folder (every node of a cluster must see it)"
        )
    bucket = rest.split("/", 1)[0]
    if not bucket:
        raise StoreError(f"{what} {value}: no bucket given; give s3://BUCKET/PREFIX")
    if "@" in bucket or ":" in bucket or "?" in rest or "#" in rest:
        # Never echo it: it may hold credentials (s3://KEY:SECRET@bucket/...).
        raise StoreError(
            f"{what}: an s3:// location is s3://BUCKET/PREFIX, with no credentials, port or "
            "options in it; give credentials and the endpoint in the environment "
            "(AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL)"
        )
    if "//" in rest.rstrip("/"):
        raise StoreError(f"{what} {value}: an empty folder name ('//') in the path")
    return StorePath(f"{scheme}://", rest)


def _filesystem(scheme: str, bucket: str) -> Any:

    try:
        # from_uri reads the region, AWS_ENDPOINT_URL and the credentials chain.
        fs, _ = pyarrow.fs.FileSystem.from_uri(f"{scheme}{bucket}")
    except (OSError, ValueError) as error:
        raise StoreError(f"{scheme}{bucket}: cannot open the store: {_one_line(error)}") from None
    return fs


# Opened filesystems, by (scheme, bucket, endpoint): the endpoint is in the key, as a
# process that is given another AWS_ENDPOINT_URL must not reach the old server.
_FILESYSTEMS: dict[tuple[str, str, str], Any] = {}
_PATIENT: dict[tuple[str, str, str], Any] = {}
STORE_ATTEMPTS = 13  # pyarrow's retries of one request (see with_patience)

# An outage of the store up to this long is waited out, call by call, with backoff;
# only a longer one fails the call (and so the trial, or the driver).
OUTAGE_PATIENCE_S = 600.0
SLOW_S = 10.0  # a call that took longer is said to have (once a minute at most)
BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0)  # then every 15 s
# What an S3 error says when the store did not answer, as opposed to a definite answer
# (no such key, access denied), which is never retried.
TRANSIENT_MARKS = (
    "NETWORK_CONNECTION",
    "curlCode",
    "SERVICE_UNAVAILABLE",
    "SLOW_DOWN",
    "INTERNAL_FAILURE",
    "REQUEST_TIMEOUT",
    "THROTTLING",
    "HTTP response code: 5",
)


def transient(error: BaseException) -> bool:
    """True when ``error`` says the store did not answer, not what it answered."""
    definite = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)
    if not isinstance(error, OSError) or isinstance(error, definite):
        return False
    text = str(error)
    return any(mark in text for mark in TRANSIENT_MARKS)


class _Outage:
    """One process's view of the store's outages: said once as each begins and ends."""

    def __init__(self) -> None:
        import threading

        self.lock = threading.Lock()
        self.since: float | None = None
        self.said_slow: float | None = None

    def waiting(self, where: str, error: BaseException, patience_s: float) -> None:
        import time

        with self.lock:
            if self.since is None:
                self.since = time.monotonic()
                print(
                    f"aesweep: the store {where} is not answering ({_one_line(error)[:160]}); "
                    f"waiting up to {patience_s:.0f} s, retrying with backoff",
                    flush=True,
                )

    def slow(self, where: str, seconds: float) -> None:
        import time

        with self.lock:
            now = time.monotonic()
            if self.said_slow is None or now - self.said_slow > 60:
                self.said_slow = now
                print(f"aesweep: the store {where} took {seconds:.0f} s to answer", flush=True)

    def answered(self, where: str) -> None:
        import time

        with self.lock:
            if self.since is not None:
                print(
                    f"aesweep: the store {where} answers again, "
                    f"after {time.monotonic() - self.since:.0f} s",
                    flush=True,
                )
                self.since = None


_OUTAGE = _Outage()


def patiently(where: str, call: Any, patience_s: float = OUTAGE_PATIENCE_S) -> Any:
    """``call()``, retried with backoff while the store does not answer, up to
    ``patience_s``; a definite answer (an error or not) returns at once."""
    import time

    start = time.monotonic()
    attempt = 0
    while True:
        try:
            result = call()
        except OSError as error:
            waited = time.monotonic() - start
            if not transient(error) or waited >= patience_s:
                raise
            _OUTAGE.waiting(where, error, patience_s)
            delay = BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]
            time.sleep(min(delay, max(0.0, patience_s - waited)))
            attempt += 1
            continue
        if attempt:
            _OUTAGE.answered(where)
        elif time.monotonic() - start > SLOW_S:  # pyarrow's own retries waited it out
            _OUTAGE.slow(where, time.monotonic() - start)
        return result


def with_patience(fs: Any) -> Any:
    """An S3 filesystem like ``fs`` whose requests pyarrow retries through an outage.

    pyarrow's default gives up after 3 attempts, within a second or two; this one makes
    :data:`STORE_ATTEMPTS` with exponential backoff (25 ms doubling: about 200 s in all).
    The retry strategy does not survive pickling, so each process that receives a
    filesystem (a trial worker gets Tune's) applies this to its own copy.
    """
    if not isinstance(fs, pyarrow.fs.S3FileSystem):
        return fs
    options = fs.__reduce__()[1][0]
    strategy = pyarrow.fs.AwsDefaultS3RetryStrategy(max_attempts=STORE_ATTEMPTS)
    return pyarrow.fs.S3FileSystem(**options, retry_strategy=strategy)


class StorePath:
    """A file or folder in an object store, addressed like a ``Path`` (see the module)."""

    def __init__(self, scheme: str, path: str, known_type: Any = None) -> None:
        self.scheme = scheme  # "s3://"
        self.path = path.strip("/")  # "bucket/key/parts"
        self._known_type = known_type  # from the listing that found it (saves a request)

    def __getstate__(self) -> dict[str, Any]:
        return {"scheme": self.scheme, "path": self.path, "_known_type": None}

    # -- naming ------------------------------------------------------------------------

    @property
    def fs(self) -> Any:
        """The store's filesystem, whose requests are retried through an outage."""
        bucket = self.path.split("/", 1)[0]
        key = (self.scheme, bucket, os.environ.get("AWS_ENDPOINT_URL", ""))
        if key not in _PATIENT:
            _PATIENT[key] = with_patience(self.impatient_fs)
        return _PATIENT[key]

    @property
    def impatient_fs(self) -> Any:
        """The store's filesystem with pyarrow's default retries: for the checks made
        before a run, which should fail at once on an endpoint that never answers."""
        bucket = self.path.split("/", 1)[0]
        key = (self.scheme, bucket, os.environ.get("AWS_ENDPOINT_URL", ""))
        if key not in _FILESYSTEMS:
            _FILESYSTEMS[key] = _filesystem(self.scheme, bucket)
        return _FILESYSTEMS[key]

    def tune_storage(self) -> dict[str, Any]:
        """Tune's ``storage_path`` and ``storage_filesystem`` for this folder, so that
        Tune (in the driver and in every trial worker) waits out outages too."""
        return {"storage_path": self.path, "storage_filesystem": self.fs}

    def __truediv__(self, name: str) -> StorePath:
        return StorePath(self.scheme, f"{self.path}/{name}")

    def __str__(self) -> str:
        return f"{self.scheme}{self.path}"

    def __repr__(self) -> str:
        return f"StorePath({str(self)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, StorePath) and str(other) == str(self)

    def __hash__(self) -> int:
        return hash(str(self))

    def __lt__(self, other: StorePath) -> bool:
        return str(self) < str(other)

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    @property
    def stem(self) -> str:
        name = self.name
        return name.rsplit(".", 1)[0] if "." in name[1:] else name

    @property
    def parent(self) -> StorePath:
        head = self.path.rsplit("/", 1)[0] if "/" in self.path else self.path
        return StorePath(self.scheme, head)

    def absolute(self) -> StorePath:
        return self

    # -- queries -----------------------------------------------------------------------

    def _patiently(self, call: Any) -> Any:
        return patiently(f"{self.scheme}{self.path.split('/', 1)[0]}", call)

    def _type(self) -> Any:

        if self._known_type is not None:
            return self._known_type
        info = self._patiently(lambda: self.fs.get_file_info(self.path))
        if info.type == pyarrow.fs.FileType.NotFound and "/" not in self.path:
            return pyarrow.fs.FileType.Directory  # a bucket, empty or not
        return info.type

    def exists(self) -> bool:

        return bool(self._type() != pyarrow.fs.FileType.NotFound)

    def is_dir(self) -> bool:

        return bool(self._type() == pyarrow.fs.FileType.Directory)

    def is_file(self) -> bool:

        return bool(self._type() == pyarrow.fs.FileType.File)

    def iterdir(self) -> Iterator[StorePath]:

        selector = pyarrow.fs.FileSelector(self.path, allow_not_found=True)
        infos = self._patiently(lambda: self.fs.get_file_info(selector))
        for info in sorted(infos, key=lambda i: i.path):
            yield StorePath(self.scheme, info.path, info.type)

    def glob(self, pattern: str) -> Iterator[StorePath]:
        """Matches of ``pattern`` (``*`` and ``?`` within one level; no ``**``)."""
        level = [self]
        for part in pattern.split("/"):
            if not any(c in part for c in "*?["):
                level = [p / part for p in level if (p / part).exists()]
                continue
            level = [c for p in level for c in p.iterdir() if fnmatch.fnmatchcase(c.name, part)]
        yield from sorted(level)

    # -- contents ----------------------------------------------------------------------

    def read_bytes(self) -> bytes:
        def read() -> bytes:
            with self.fs.open_input_stream(self.path) as f:
                return bytes(f.read())

        try:
            return bytes(self._patiently(read))
        except FileNotFoundError:
            raise FileNotFoundError(f"{self}: no such file") from None

    def read_text(self, encoding: str = "utf-8") -> str:
        return self.read_bytes().decode(encoding)

    def write_bytes(self, data: bytes) -> None:
        """One upload: an object store shows the object whole or not at all."""

        def write() -> None:
            with self.fs.open_output_stream(self.path) as f:
                f.write(data)

        failpoints.hit("store-upload", path=str(self))
        self._patiently(write)

    def write_text(self, text: str, encoding: str = "utf-8") -> None:
        self.write_bytes(text.encode(encoding))

    def mkdir(self, parents: bool = True, exist_ok: bool = True) -> None:
        # (Object stores: nothing to make.)
        self._patiently(lambda: self.fs.create_dir(self.path, recursive=True))

    def unlink(self, missing_ok: bool = False) -> None:
        try:
            self._patiently(lambda: self.fs.delete_file(self.path))
        except FileNotFoundError:
            if not missing_ok:
                raise

    def upload(self, local: Path, last: str = "report.md") -> None:
        """Copy a local file or folder here, a file named ``last`` after the others (so
        a reader who finds the new report.md finds the plots it shows)."""
        if local.is_dir():
            for child in sorted(local.iterdir(), key=lambda c: (c.name == last, c.name)):
                (self / child.name).upload(child)
        else:
            self.write_bytes(local.read_bytes())

    def download(self, local: Path) -> None:
        """Copy this file here to ``local`` (atomically: a reader never sees half)."""
        local.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=local.parent, prefix=f".{local.name}.")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(self.read_bytes())
            os.replace(tmp, local)
        finally:
            Path(tmp).unlink(missing_ok=True)


AnyPath = Path | StorePath


def tune_storage(path: AnyPath) -> dict[str, Any]:
    """Ray Tune's ``storage_path`` (and ``storage_filesystem``) for the folder ``path``."""
    if isinstance(path, StorePath):
        return path.tune_storage()
    return {"storage_path": str(path)}


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())[:300]


def missing_bucket(path: StorePath) -> str | None:
    """ "no bucket ..." when ``path``'s bucket does not exist, else None."""

    bucket = path.path.split("/", 1)[0]
    try:
        info = path.impatient_fs.get_file_info(bucket)
    except (OSError, ValueError) as error:
        raise StoreError(f"{path}: cannot reach the store: {_one_line(error)}") from None
    if info.type == pyarrow.fs.FileType.NotFound:
        return f"no bucket {bucket!r} there; create it first"
    return None


def check_store(path: StorePath) -> str | None:
    """Why files cannot be written under ``path`` (no bucket, no access), or None.

    The write check goes where it leaves no trace: into ``path`` or its parent when
    they exist already (deleting an object's last sibling makes S3 keep an empty
    folder marker).
    """
    try:
        problem = missing_bucket(path)
        if problem:
            return problem
        # (Not at the bucket's root: a policy may allow only the prefix.)
        parent_ok = "/" in path.parent.path and path.parent.exists()
        folder = path.parent if not path.exists() and parent_ok else path
        probe = folder / f".aesweep-write-check-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink(missing_ok=True)
    except (OSError, ValueError) as error:
        return f"cannot write there: {_one_line(error)}"
    return None


@contextlib.contextmanager
def local_copy(path: AnyPath) -> Iterator[Path | None]:
    """The file as a local path (downloaded to a temporary folder if remote); None if absent."""
    if not isinstance(path, StorePath):
        yield path if path.exists() else None
        return
    if not path.is_file():
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="aesweep-") as tmp:
        local = Path(tmp) / path.name
        path.download(local)
        yield local


@contextlib.contextmanager
def local_folder(path: AnyPath) -> Iterator[Path]:
    """A local folder to write into; for a remote ``path``, uploaded there at the end.

    Nothing is uploaded if the block fails, so a store never holds half the output.
    """
    if not isinstance(path, StorePath):
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="aesweep-") as tmp:
        yield Path(tmp)
        path.upload(Path(tmp))


def local_mirror(path: StorePath, purpose: str) -> Path:
    """A local folder of this user's for ``path``'s working copies (the Optuna journal).

    ``$TMPDIR/aesweep-store-UID/HASH/PURPOSE``, HASH over the endpoint and the URI: the
    same for every run of this sweep on this machine (a resume here finds its journal),
    private to the user (0700, checked: another user could otherwise edit a journal
    that is then copied into the bucket).
    """
    import hashlib

    endpoint = os.environ.get("AWS_ENDPOINT_URL", "")
    digest = hashlib.sha256(f"{endpoint}\0{path}".encode()).hexdigest()[:16]
    root = Path(tempfile.gettempdir()) / f"aesweep-store-{os.getuid()}"
    root.mkdir(mode=0o700, exist_ok=True)
    info = root.stat()
    if info.st_uid != os.getuid() or info.st_mode & 0o077:
        raise StoreError(f"{root}: not this user's private folder (owner or mode); remove it")
    folder = root / digest / purpose
    folder.mkdir(parents=True, exist_ok=True)
    return folder
