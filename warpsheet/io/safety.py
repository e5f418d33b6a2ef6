"""Run files are data, never pointers: the check every HDF5 opener of warpsheet calls
before it reads or writes anything.

HDF5 lets a file point elsewhere: an external link makes `f["a"]` open another file,
a dataset with external storage keeps its bytes in some other file (and a write
through it writes *that* file), a virtual dataset maps other files' datasets, and a
filter may name a plugin library that HDF5 loads from disk. None of that is written
by warpsheet, so a file that uses any of it did not come from us and is refused
(`check_plain_hdf5`). What is allowed: hard links, plain (contiguous, compact or
chunked) datasets, and the filters in ALLOWED_FILTERS. See docs/security.md.
"""

from __future__ import annotations

import collections
from pathlib import Path

import h5py
from h5py import h5d, h5g, h5l, h5o, h5z

from warpsheet.io.errors import RunFileError

# Filters HDF5 applies from its own code (no plugin library is loaded for them).
ALLOWED_FILTERS = {h5z.FILTER_DEFLATE: "gzip", h5z.FILTER_SHUFFLE: "shuffle", h5z.FILTER_FLETCHER32: "fletcher32"}
LINK_KINDS = {h5l.TYPE_SOFT: "a soft link", h5l.TYPE_EXTERNAL: "an external link"}


def check_plain_hdf5(f: h5py.File, source: str, error: type[Exception] = RunFileError) -> None:
    """Raise `error` naming the object if the open file `f` holds anything but plain data:
    a soft, external or user-defined link, a virtual dataset, a dataset with external
    storage, a filter other than gzip/shuffle/fletcher32, or an object reference. A file
    whose structure cannot be walked (damaged metadata: HDF5 raises RuntimeError, OSError,
    ...) is refused the same way."""
    try:
        _check_plain(f, source, error)
    except (RuntimeError, OSError, KeyError, ValueError, TypeError) as exc:
        if isinstance(exc, error):
            raise
        raise error(
            f"run file '{source}': damaged HDF5 structure ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0][:160] if str(exc) else ''})"
        ) from None


# Bounds on a file's structure. warpsheet's files are a few levels deep and hold at most some
# hundreds of objects; a crafted file nested thousands of levels deep crashed HDF5's recursive
# visitors (H5Lvisit, H5Ovisit) and took minutes below that, so the walk is iterative and bounded.
def utf8_problem(text: str) -> str | None:
    """Why an attribute's text is not UTF-8 (h5py hands undecodable bytes over as lone
    surrogates), or None."""
    try:
        text.encode()
    except UnicodeEncodeError as exc:
        return f"is not UTF-8 text (byte 0x{ord(text[exc.start]) & 0xFF:02x} at character {exc.start})"
    return None


MAX_JSON_CHARS = 4 * 2**20
MAX_JSON_DEPTH = 32


def load_json(text):
    """JSON from an attribute or a manifest, bounded: at most MAX_JSON_CHARS characters and
    MAX_JSON_DEPTH levels of nesting (a 100000-deep list was a RecursionError traceback).
    Raises ValueError for anything else, as json.loads does for bad syntax."""
    import json

    if not isinstance(text, str):
        raise ValueError(f"not text but {type(text).__name__}")
    if len(text) > MAX_JSON_CHARS:
        raise ValueError(f"{len(text)} characters, more than {MAX_JSON_CHARS}")
    depth = 0
    quoted = escaped = False
    for ch in text:
        if quoted:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                quoted = False
        elif ch == '"':
            quoted = True
        elif ch in "[{":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                raise ValueError(f"nested more than {MAX_JSON_DEPTH} levels deep")
        elif ch in "]}":
            depth -= 1
    return json.loads(text)


MAX_DEPTH = 32
MAX_OBJECTS = 20000  # objects and attributes together


def _check_plain(f: h5py.File, source: str, error: type[Exception]) -> None:
    link_problems: list[str] = []
    problems: list[str] = []
    budget = [MAX_OBJECTS]

    def spend(n: int) -> None:
        budget[0] -= n
        if budget[0] < 0:
            raise error(
                f"run file '{source}': refused, more than {MAX_OBJECTS} objects and attributes "
                "(warpsheet files hold far fewer)"
            )

    spend(_attribute_count(f.id))
    _check_attrs(f, "/", problems)
    seen = {hash(f.id)}
    queue = collections.deque([("", f.id, 0)])
    while queue:  # breadth first, by hard links only, never by recursion
        prefix, gid, depth = queue.popleft()
        links: list[tuple[bytes, int]] = []

        def collect(name, info):
            links.append((name, info.type))
            return 1 if len(links) > budget[0] else None  # stop early: over the bound anyway

        gid.links.iterate(collect, info=True)
        spend(len(links))
        for name, kind in links:
            where = f"{prefix}/{name.decode(errors='replace')}"
            if kind != h5l.TYPE_HARD:  # reported, never followed
                link_problems.append(f"{where} is {LINK_KINDS.get(kind, 'a user-defined link')}")
                continue
            oid = h5o.open(gid, name)
            if hash(oid) in seen:  # a second hard link to an object already checked (or a cycle)
                continue
            seen.add(hash(oid))
            spend(_attribute_count(oid))
            if isinstance(oid, h5g.GroupID):
                if depth + 1 > MAX_DEPTH:
                    raise error(
                        f"run file '{source}': refused, {where[:200]} is nested more than {MAX_DEPTH} "
                        "groups deep (warpsheet files are a few levels deep)"
                    )
                obj = h5py.Group(oid)
                queue.append((where, oid, depth + 1))
            elif isinstance(oid, h5d.DatasetID):
                obj = h5py.Dataset(oid)
                problems.extend(_dataset_problems(obj, where))
            else:
                obj = h5py.Datatype(oid)
            _check_attrs(obj, where, problems)
    if link_problems:
        raise error(
            f"run file '{source}': refused, {link_problems[0]} (warpsheet files hold only data, "
            "never links to other objects or files)"
        )
    if problems:
        raise error(f"run file '{source}': refused, {problems[0]} (warpsheet files hold only their own data)")


def _attribute_count(oid) -> int:
    return int(h5o.get_info(oid).num_attrs)


def _dataset_problems(ds: h5py.Dataset, where: str) -> list[str]:
    plist = ds.id.get_create_plist()
    if plist.get_layout() == h5d.VIRTUAL or ds.is_virtual:
        return [f"{where} is a virtual dataset (its data lives in other files)"]
    if plist.get_external_count() > 0:
        name = plist.get_external(0)[0]
        return [f"{where} keeps its data in an external file ({name.decode(errors='replace')!r})"]
    for i in range(plist.get_nfilters()):
        code, _flags, _values, fname = plist.get_filter(i)
        if code not in ALLOWED_FILTERS:
            return [
                f"{where} uses HDF5 filter {code} ({fname.decode(errors='replace')!r}); "
                f"allowed: {', '.join(ALLOWED_FILTERS.values())}"
            ]
    if _is_reference(ds.dtype):
        return [f"{where} holds object references"]
    return []


def _check_attrs(obj, where: str, problems: list[str]) -> None:
    for name in obj.attrs:
        if _is_reference(obj.attrs.get_id(name).dtype):
            problems.append(f"attribute {name!r} of {where} holds object references")


def _is_reference(dtype) -> bool:
    if h5py.check_dtype(ref=dtype) is not None:
        return True
    if dtype.fields:
        return any(_is_reference(dtype.fields[k][0]) for k in dtype.fields)
    base = h5py.check_dtype(vlen=dtype)
    return base is not None and base not in (str, bytes) and _is_reference(base)


# Deflate cannot compress by more than about 1032:1, so a dataset whose stored bytes are
# fewer than this fraction of its size was never written whole (resized, truncated or edited).
DEFLATE_MAX_RATIO = 1032


def unwritten_part(ds: h5py.Dataset) -> str | None:
    """Why `ds` cannot hold data for all its elements (a damaged or crafted file), or None.
    Reading such a dataset would return fill values, or ask for its full size in memory."""
    if ds.nbytes == 0 or ds.id.get_create_plist().get_layout() == h5d.COMPACT:
        return None
    stored = ds.id.get_storage_size()
    filtered = ds.id.get_create_plist().get_nfilters() > 0
    if stored * (DEFLATE_MAX_RATIO if filtered else 1) < ds.nbytes:
        return f"has shape {ds.shape} ({ds.nbytes} bytes) but only {stored} bytes are stored"
    return None


def open_plain(path, where: str, error: type[Exception] = RunFileError) -> h5py.File:
    """An existing HDF5 file opened for reading and checked as plain data; `where` ("run file
    'x'", "scene.initial = ...") starts the messages for a missing or unreadable file."""
    try:
        if not Path(path).is_file():
            raise error(f"{where}: no such file")
    except OSError as exc:  # a name too long, a directory we may not enter
        raise error(f"{where}: cannot be read ({exc.strerror})") from None
    try:
        return open_checked(path, "r", error=error)
    except OSError as exc:
        raise error(f"{where}: not a readable HDF5 file ({exc})") from None


def open_checked(path, mode: str, source: str | None = None, error: type[Exception] = RunFileError) -> h5py.File:
    """h5py.File(path, mode) that has passed `check_plain_hdf5` (closed again if not)."""
    f = h5py.File(path, mode)
    try:
        check_plain_hdf5(f, str(path) if source is None else source, error)
    except BaseException:
        f.close()
        raise
    return f
