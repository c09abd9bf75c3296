"""One file over HTTP with stdlib ``urllib``: resumable, verified, atomic (:func:`download_file`).

Each file is downloaded to ``NAME.part`` and renamed only once complete and verified (size from
``Content-Length`` / ``Content-Range``, an optional expected size and SHA-256); ``NAME.part.json``
keeps the URL, validator (``ETag``, else ``Last-Modified``) and size of its first response. A cut
transfer resumes with ``Range`` + ``If-Range``, in the same call (``retries``) or the next one; a
``206`` from another byte, with a bad ``Content-Range`` or another size restarts from byte 0, and
a ``200`` (file changed, or ranges ignored) replaces the ``.part``.

:mod:`.download` (the BOP archives of each dataset) uses it and re-exports :func:`download_file`
and :class:`DownloadError`.
"""

import hashlib
import http.client
import json
import os
import re
import time
import urllib.error
import urllib.request
import warnings
from pathlib import Path

from tqdm.auto import tqdm

_CONTENT_RANGE = re.compile(r"bytes (\d+)-(\d+)/(\d+|\*)")


class DownloadError(RuntimeError):
    """A download or unpack failed; the message says which URL or file and what to do."""


class _Restart(Exception):
    """Internal: the partial file was discarded; try again from byte 0."""


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _mismatch(path, size=None, sha256=None):
    """What is wrong with ``path`` against an expected size (bytes) and SHA-256; ``None`` if fine."""
    got = path.stat().st_size
    if size is not None and got != size:
        return f"size mismatch ({got} bytes, expected {size})"
    if sha256 is not None and (digest := _sha256(path)) != sha256.lower():
        return f"checksum mismatch (sha256 {digest}, expected {sha256})"
    return None


def _sidecar(part):
    return part.with_name(part.name + ".json")


def _discard(part):
    """Delete a partial download and its sidecar."""
    part.unlink(missing_ok=True)
    _sidecar(part).unlink(missing_ok=True)


def _resume_point(url, part):
    """``(bytes to resume from, sidecar dict)``; a ``.part`` without a matching sidecar is discarded."""
    if not part.exists():
        _sidecar(part).unlink(missing_ok=True)
        return 0, {}
    try:
        meta = json.loads(_sidecar(part).read_text())
    except (OSError, ValueError):
        meta = None
    if not isinstance(meta, dict) or meta.get("url") != url:
        warnings.warn(f"discarding {part}: {_sidecar(part).name} does not vouch for its bytes "
                      f"from {url}; downloading from byte 0", stacklevel=4)
        _discard(part)
        return 0, {}
    return part.stat().st_size, meta


def _validator(headers):
    """A strong ``ETag``, else ``Last-Modified``, for ``If-Range``; ``None`` if neither."""
    etag = headers.get("ETag")
    if etag and not etag.startswith("W/"):
        return etag
    return headers.get("Last-Modified")


def _open(url, have, validator, timeout):
    headers = {"User-Agent": "minireg-download"}
    if have:
        headers["Range"] = f"bytes={have}-"
        if validator:
            headers["If-Range"] = validator
    return urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)


def _check_206(url, part, headers, have, meta):
    """Total size (bytes or ``None``) of a ``206`` that continues ``part`` at byte ``have``.

    Raises :class:`_Restart` (``part`` discarded) if its ``Content-Range`` is missing or garbled,
    starts at another byte, or reports another total than the first response.
    """
    raw = headers.get("Content-Range") or ""
    m = _CONTENT_RANGE.fullmatch(raw.strip())
    start, end = (int(m[1]), int(m[2])) if m else (0, -1)
    total = int(m[3]) if m and m[3] != "*" else None
    problem = None
    if end < start or (total is not None and end >= total):  # also no match: end < start
        problem = f"a 206 with Content-Range {raw!r}"
    elif start != have:
        problem = f"bytes from {start} when asked from {have}"
    elif total is not None and meta.get("total") not in (None, total):
        problem = f"a total of {total} bytes, not the {meta['total']} it first reported"
    if problem:
        _discard(part)
        raise _Restart(f"{url} sent {problem}; discarded {part}, starting again from byte 0")
    return total if total is not None else meta.get("total")


def _copy(resp, part, have, total, chunk, progress):
    """Append the body of ``resp`` to ``part`` (``have`` bytes long); returns bytes on disk."""
    with open(part, "ab") as f, tqdm(total=total, initial=have, unit="B", unit_scale=True,
                                     desc=part.name[:-5], disable=not progress) as bar:
        while True:
            try:
                buf = resp.read(chunk)
            except (http.client.IncompleteRead, OSError):
                break
            if not buf:
                break
            f.write(buf)
            have += len(buf)
            bar.update(len(buf))
    return have


def _transfer(url, part, timeout, chunk, progress):
    """One attempt: append to ``part`` from where it ends. Returns ``(bytes on disk, total)``."""
    have, meta = _resume_point(url, part)
    try:
        resp = _open(url, have, meta.get("validator"), timeout)
    except urllib.error.HTTPError as e:
        total = re.search(r"/(\d+)", e.headers.get("Content-Range", "") or "")
        if e.code == 416 and have and total and int(total.group(1)) == have \
                and meta.get("total") in (None, have):
            return have, have  # already complete
        if e.code == 416:  # our .part is not a prefix the server knows: start again
            _discard(part)
            raise _Restart(f"{url} refused the range request from byte {have}") from None
        raise DownloadError(f"HTTP {e.code} ({e.reason}) for {url}") from None
    with resp:
        if resp.status == 206:
            total = _check_206(url, part, resp.headers, have, meta)
        elif resp.status == 200:  # the whole file: new, changed since the .part, or Range ignored
            length = resp.headers.get("Content-Length") or ""
            have, total = 0, int(length) if length.isdigit() else None
        else:
            raise DownloadError(f"unexpected HTTP {resp.status} for {url}")
        if not have:
            part.write_bytes(b"")  # truncate before the sidecar vouches for it
            _sidecar(part).write_text(json.dumps(
                {"url": url, "validator": _validator(resp.headers), "total": total}))
        have = _copy(resp, part, have, total, chunk, progress)
    return have, total


def download_file(url, dest, *, expected_size=None, sha256=None, retries=3, retry_wait=1.0,
                  timeout=60.0, chunk=1 << 20, progress=True):
    """Download ``url`` to ``dest`` atomically and resumably.

    Args:
        expected_size: bytes, checked against the server's size and the file; optional.
        sha256: hex digest checked before the final rename; optional.
        retries: extra attempts after a failed, cut-off or untrustworthy transfer (a cut-off one
            resumes with ``Range``; an untrustworthy one starts again from byte 0).
    Returns:
        ``Path`` of the complete file. An existing ``dest`` that fails ``expected_size`` /
        ``sha256`` is deleted (with a warning) and fetched again. Raises :class:`DownloadError`
        (the ``.part`` file is kept after a network failure, to resume; it is deleted after a size
        or checksum mismatch).
    """
    dest = Path(dest)
    part = dest.with_name(dest.name + ".part")
    if dest.exists():
        if (problem := _mismatch(dest, expected_size, sha256)) is None:
            return dest
        warnings.warn(f"{dest}: {problem}; deleted it, downloading it again", stacklevel=2)
        dest.unlink()
    dest.parent.mkdir(parents=True, exist_ok=True)
    last = None
    for attempt in range(retries + 1):
        if attempt:
            time.sleep(retry_wait * attempt)
        try:
            have, total = _transfer(url, part, timeout, chunk, progress)
        except _Restart as e:
            last = DownloadError(str(e))
            continue
        except (urllib.error.URLError, OSError) as e:
            reason = getattr(e, "reason", e)
            resume = f"Rerun to resume from {part}" if part.exists() else "Rerun"
            last = DownloadError(f"could not reach {url} ({reason}); are you offline? "
                                 f"{resume} or pass another base URL.")
            continue
        if expected_size is not None and total is not None and total != expected_size:
            _discard(part)
            raise DownloadError(f"size mismatch for {url}: server reports {total} bytes, "
                                f"expected {expected_size}")
        if total is None or have == total:
            break
        if have > total:
            _discard(part)
            last = DownloadError(f"{url} sent {have} bytes of a {total}-byte file; discarded {part}")
            continue
        last = DownloadError(f"transfer of {url} cut off at {have} of {total} bytes; "
                             f"rerun to resume from {part}")
    else:
        raise last
    if (problem := _mismatch(part, expected_size if total is None else total, sha256)) is None:
        os.replace(part, dest)
        _sidecar(part).unlink(missing_ok=True)
        return dest
    _discard(part)
    raise DownloadError(f"{problem} for {url}; deleted {part}, rerun to download it from byte 0")
