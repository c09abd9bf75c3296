"""Downloads against a real http.server on 127.0.0.1 (started here, in a thread); no internet."""

import hashlib
import io
import json
import re
import socket
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from minireg.data import download as dl

PAYLOAD = bytes(range(256)) * 4000  # ~1 MB


SHIFT = 500  # bytes a "shift" answer starts before the asked offset


class _Handler(BaseHTTPRequestHandler):
    """Serves ``server.files`` with ``server.validators`` (header dicts) and ``If-Range``.

    Paths in ``server.cut`` send half the body on their first GET; ``server.quirks[path]`` makes
    the next ranged answer misbehave once: "shift" (206 from SHIFT bytes earlier), "garbled" /
    "none" / "overrun" (bad Content-Range), "star-half" (206 of half the rest, total "*"),
    "ignore" (200, the whole file).
    """

    def do_GET(self):  # the name http.server dispatches to
        srv = self.server
        srv.log.append((self.path, self.headers.get("Range")))
        srv.if_range.append(self.headers.get("If-Range"))
        body, validators = srv.files.get(self.path), srv.validators.get(self.path, {})
        if body is None:
            self.send_error(404)
            return
        n, start, status = len(body), 0, 200
        m = re.match(r"bytes=(\d+)-", self.headers.get("Range") or "")
        if_range = self.headers.get("If-Range")
        if m and (if_range is None or if_range in validators.values()):
            start, status = int(m.group(1)), 206
            if start >= n:
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{n}")
                self.end_headers()
                return
        quirk = srv.quirks.pop(self.path, None) if status == 206 else None
        start -= SHIFT if quirk == "shift" else 0
        end = start + (n - start) // 2 - 1 if quirk == "star-half" else n - 1
        status = 200 if quirk == "ignore" else status
        start = 0 if quirk == "ignore" else start
        content_range = {"garbled": "bytes garbage", "none": None, "overrun": f"bytes {start}-{n}/{n}",
                         "star-half": f"bytes {start}-{end}/*"}.get(quirk, f"bytes {start}-{end}/{n}")
        self.send_response(status)
        for key, value in validators.items():
            self.send_header(key, value)
        self.send_header("Content-Length", str(end + 1 - start))
        if status == 206 and content_range:
            self.send_header("Content-Range", content_range)
        self.end_headers()
        if self.path in srv.cut:
            srv.cut.discard(self.path)
            self.wfile.write(body[start:start + (end + 1 - start) // 2])
            self.wfile.flush()
            self.connection.shutdown(socket.SHUT_RDWR)
            return
        self.wfile.write(body[start:end + 1])

    def log_message(self, *args):
        pass


@pytest.fixture
def server():
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    srv.files, srv.cut, srv.log = {"/f.bin": PAYLOAD}, set(), []
    srv.validators, srv.quirks, srv.if_range = {}, {}, []
    thread = threading.Thread(target=srv.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    srv.url = f"http://127.0.0.1:{srv.server_address[1]}"
    yield srv
    srv.shutdown()
    srv.server_close()
    thread.join(timeout=5)


def _closed_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


OPTS = {"progress": False, "retry_wait": 0.0, "timeout": 5.0}


def test_success_is_atomic(server, tmp_path):
    dest = dl.download_file(server.url + "/f.bin", tmp_path / "f.bin",
                            expected_size=len(PAYLOAD),
                            sha256=hashlib.sha256(PAYLOAD).hexdigest(), **OPTS)
    assert dest.read_bytes() == PAYLOAD and not (tmp_path / "f.bin.part").exists()
    n = len(server.log)
    dl.download_file(server.url + "/f.bin", dest, **OPTS)
    assert len(server.log) == n, "a complete file is not fetched again"


def test_cut_transfer_resumes_with_range_next_call(server, tmp_path):
    server.cut.add("/f.bin")
    dest = tmp_path / "f.bin"
    with pytest.raises(dl.DownloadError, match="cut off"):
        dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    part = tmp_path / "f.bin.part"
    assert not dest.exists() and 0 < part.stat().st_size < len(PAYLOAD)
    have = part.stat().st_size
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert dest.read_bytes() == PAYLOAD and not part.exists()
    assert server.log[-1] == ("/f.bin", f"bytes={have}-")


def test_cut_transfer_resumes_within_one_call(server, tmp_path):
    server.cut.add("/f.bin")
    dest = dl.download_file(server.url + "/f.bin", tmp_path / "f.bin", retries=2, **OPTS)
    assert dest.read_bytes() == PAYLOAD
    assert [r for _, r in server.log] == [None, f"bytes={len(PAYLOAD) // 2}-"]


def test_size_mismatch(server, tmp_path):
    with pytest.raises(dl.DownloadError, match="size mismatch"):
        dl.download_file(server.url + "/f.bin", tmp_path / "f.bin",
                         expected_size=len(PAYLOAD) + 1, **OPTS)
    assert not any(tmp_path.iterdir())


def test_checksum_mismatch(server, tmp_path):
    with pytest.raises(dl.DownloadError, match="checksum mismatch"):
        dl.download_file(server.url + "/f.bin", tmp_path / "f.bin", sha256="0" * 64, **OPTS)
    assert not any(tmp_path.iterdir()), "neither the file nor a bad .part may remain"


def test_unreachable_address_fails_clearly(tmp_path):
    url = f"http://127.0.0.1:{_closed_port()}/f.bin"
    with pytest.raises(dl.DownloadError, match="could not reach .* offline"):
        dl.download_file(url, tmp_path / "f.bin", retries=1, **OPTS)
    assert not (tmp_path / "f.bin").exists()


def test_http_error_names_the_url(server, tmp_path):
    with pytest.raises(dl.DownloadError, match="HTTP 404.*missing.zip"):
        dl.download_file(server.url + "/missing.zip", tmp_path / "m.zip", **OPTS)


def _zip(entries):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, text in entries.items():
            zf.writestr(name, text)
    return buf.getvalue()


def _serve_bop(server, ds, with_top_folder=("base",)):
    for d, part in dl.PLANS[ds]:
        prefix = f"{d}/" if part in with_top_folder else ""
        server.files[f"/{d}/{d}_{part}.zip"] = _zip({f"{prefix}{part}/info.txt": f"{d} {part}"})


def test_download_bop_fetches_the_plan_and_unpacks(server, tmp_path):
    _serve_bop(server, "lmo")
    out = dl.download_bop("lmo", tmp_path, base_url=server.url, progress=False, retry_wait=0.0)
    assert out == tmp_path.resolve() / "lmo"
    assert (tmp_path / "lmo/base/info.txt").read_text() == "lmo base"  # zip with top "lmo/"
    assert (tmp_path / "lmo/test_bop19/info.txt").exists()  # zip without a top folder
    assert (tmp_path / "lm/models/info.txt").read_text() == "lm models"  # LM-O uses LM's models
    assert (tmp_path / "lm/train_pbr/info.txt").exists()
    assert not (tmp_path / "archives").exists(), "archives are removed after unpacking"
    n = len(server.log)
    dl.download_bop("lmo", tmp_path, base_url=server.url, progress=False)
    assert len(server.log) == n, "a rerun skips unpacked archives"


def test_half_archive_is_never_unpacked(server, tmp_path):
    _serve_bop(server, "tudl")
    server.cut.add("/tudl/tudl_models.zip")
    with pytest.raises(dl.DownloadError, match="cut off"):
        dl.download_bop("tudl", tmp_path, base_url=server.url, parts=["models"], retries=0,
                        progress=False)
    assert not (tmp_path / "tudl/models").exists()
    assert (tmp_path / "archives/tudl_models.zip.part").exists()
    dl.download_bop("tudl", tmp_path, base_url=server.url, parts=["models"], progress=False)
    assert (tmp_path / "tudl/models/info.txt").read_text() == "tudl models"


def test_cli_reports_offline(tmp_path, capsys, download_cli):
    with pytest.raises(SystemExit, match="error: could not reach"):
        download_cli.main(["--dataset", "tudl", "--root", str(tmp_path), "--quiet", "--retries", "0",
                  "--base-url", f"http://127.0.0.1:{_closed_port()}"])


# --- issue 11: bytes that cannot be trusted are never renamed to the final name ---------------

def _cut_once(server, dest):
    """First call: the transfer is cut at half; returns the bytes kept in ``dest.part``."""
    server.cut.add("/f.bin")
    with pytest.raises(dl.DownloadError, match="cut off"):
        dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    return (dest.parent / (dest.name + ".part")).stat().st_size


def test_206_from_another_offset_is_rejected(server, tmp_path):
    dest, part = tmp_path / "f.bin", tmp_path / "f.bin.part"
    have = _cut_once(server, dest)
    server.quirks["/f.bin"] = "shift"
    with pytest.raises(dl.DownloadError, match=f"bytes from {have - SHIFT} when asked from {have}"):
        dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert not dest.exists() and not part.exists(), "a misplaced 206 is neither kept nor renamed"
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert dest.read_bytes() == PAYLOAD and server.log[-1] == ("/f.bin", None)


def test_206_from_another_offset_restarts_within_one_call(server, tmp_path):
    server.cut.add("/f.bin")
    server.quirks["/f.bin"] = "shift"
    dest = dl.download_file(server.url + "/f.bin", tmp_path / "f.bin", retries=2, **OPTS)
    assert dest.read_bytes() == PAYLOAD
    assert [r for _, r in server.log] == [None, f"bytes={len(PAYLOAD) // 2}-", None]


@pytest.mark.parametrize("quirk", ["garbled", "none", "overrun"])
def test_206_without_a_valid_content_range_is_rejected(server, tmp_path, quirk):
    dest = tmp_path / "f.bin"
    _cut_once(server, dest)
    server.quirks["/f.bin"] = quirk
    with pytest.raises(dl.DownloadError, match="sent a 206 with Content-Range .*starting again"):
        dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert not any(tmp_path.iterdir()), "neither the file, its .part nor its sidecar remain"
    assert dl.download_file(server.url + "/f.bin", dest, **OPTS).read_bytes() == PAYLOAD


@pytest.mark.parametrize("headers, sent", [
    ({"ETag": '"v1"'}, '"v1"'),
    ({"ETag": 'W/"v1"', "Last-Modified": "Tue, 01 Dec 2026 10:00:00 GMT"},
     "Tue, 01 Dec 2026 10:00:00 GMT"),  # a weak ETag may not go into If-Range
    ({"Last-Modified": "Tue, 01 Dec 2026 10:00:00 GMT"}, "Tue, 01 Dec 2026 10:00:00 GMT"),
])
def test_resume_sends_if_range_with_the_first_validator(server, tmp_path, headers, sent):
    server.validators["/f.bin"] = headers
    dest = tmp_path / "f.bin"
    have = _cut_once(server, dest)
    assert json.loads((tmp_path / "f.bin.part.json").read_text())["validator"] == sent
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert dest.read_bytes() == PAYLOAD and not (tmp_path / "f.bin.part.json").exists()
    assert server.log[-1] == ("/f.bin", f"bytes={have}-") and server.if_range[-1] == sent


def test_file_changed_on_the_server_is_not_spliced(server, tmp_path):
    server.validators["/f.bin"] = {"ETag": '"v1"'}
    dest = tmp_path / "f.bin"
    _cut_once(server, dest)
    new = PAYLOAD[::-1]  # same size, other bytes
    server.files["/f.bin"], server.validators["/f.bin"] = new, {"ETag": '"v2"'}
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert server.if_range[-1] == '"v1"', "the resume asked for the version it started"
    assert dest.read_bytes() == new, "a 200 to the ranged request replaced the .part"


def test_server_ignoring_range_overwrites_the_part(server, tmp_path):
    dest = tmp_path / "f.bin"
    _cut_once(server, dest)
    server.quirks["/f.bin"] = "ignore"
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert dest.read_bytes() == PAYLOAD


def test_other_total_without_validator_restarts_from_zero(server, tmp_path):
    dest = tmp_path / "f.bin"
    have = _cut_once(server, dest)
    new = PAYLOAD + b"more"
    server.files["/f.bin"] = new
    dl.download_file(server.url + "/f.bin", dest, retries=1, **OPTS)
    assert dest.read_bytes() == new
    assert [r for _, r in server.log][-2:] == [f"bytes={have}-", None]


def test_complete_part_is_renamed_after_a_416(server, tmp_path):
    dest = tmp_path / "f.bin"
    _cut_once(server, dest)
    (tmp_path / "f.bin.part").write_bytes(PAYLOAD)  # as if the rename had been interrupted
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert dest.read_bytes() == PAYLOAD and server.log[-1] == ("/f.bin", f"bytes={len(PAYLOAD)}-")


def test_short_file_with_unknown_total_is_never_renamed(server, tmp_path):
    dest, part = tmp_path / "f.bin", tmp_path / "f.bin.part"
    _cut_once(server, dest)
    server.quirks["/f.bin"] = "star-half"  # 206 "bytes a-b/*": the total comes from the sidecar
    with pytest.raises(dl.DownloadError, match=f"cut off at .* of {len(PAYLOAD)} bytes"):
        dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert not dest.exists() and len(PAYLOAD) // 2 < part.stat().st_size < len(PAYLOAD)
    dl.download_file(server.url + "/f.bin", dest, retries=0, **OPTS)
    assert dest.read_bytes() == PAYLOAD


@pytest.mark.parametrize("sidecar", [None, "{not json", '{"url": "http://elsewhere/f.bin"}'])
def test_part_without_a_matching_sidecar_is_discarded(server, tmp_path, sidecar):
    (tmp_path / "f.bin.part").write_bytes(b"stale bytes of unknown origin")
    if sidecar is not None:
        (tmp_path / "f.bin.part.json").write_text(sidecar)
    with pytest.warns(UserWarning, match=r"discarding .*f\.bin\.part.*from byte 0"):
        dest = dl.download_file(server.url + "/f.bin", tmp_path / "f.bin", **OPTS)
    assert dest.read_bytes() == PAYLOAD and server.log == [("/f.bin", None)]


def test_existing_file_failing_its_checksum_is_fetched_again(server, tmp_path):
    dest = tmp_path / "f.bin"
    dest.write_bytes(PAYLOAD[:1000])
    digest = hashlib.sha256(PAYLOAD).hexdigest()
    with pytest.warns(UserWarning, match=r"f\.bin: checksum mismatch .*deleted it, downloading"):
        dl.download_file(server.url + "/f.bin", dest, sha256=digest, **OPTS)
    assert dest.read_bytes() == PAYLOAD and len(server.log) == 1
    dl.download_file(server.url + "/f.bin", dest, sha256=digest, **OPTS)
    assert len(server.log) == 1, "a file that passes its checksum is not fetched again"


def _bad_zip(kind):
    good = _zip({"models/info.txt": "tudl models " * 200})
    if kind == "truncated":
        return good[:len(good) // 2]
    return good[:60] + bytes([good[60] ^ 0xFF]) + good[61:]  # a byte of the member's data


@pytest.mark.parametrize("kind", ["truncated", "flipped"])
def test_corrupt_archive_is_deleted_and_named(server, tmp_path, kind):
    _serve_bop(server, "tudl")
    archive = tmp_path / "archives/tudl_models.zip"
    archive.parent.mkdir()
    archive.write_bytes(_bad_zip(kind))  # e.g. from a run before verified downloads
    with pytest.raises(dl.DownloadError, match=r"corrupt or truncated archive .*tudl_models\.zip"
                                               r".*deleted it, rerun"):
        dl.download_bop("tudl", tmp_path, base_url=server.url, parts=["models"], progress=False)
    assert not archive.exists() and server.log == []
    dl.download_bop("tudl", tmp_path, base_url=server.url, parts=["models"], progress=False)
    assert (tmp_path / "tudl/models/info.txt").read_text() == "tudl models"


@pytest.mark.parametrize("member", ["../evil.txt", "/abs/evil.txt"])
def test_unsafe_member_paths_are_refused(tmp_path, member):
    archive = tmp_path / "x_models.zip"
    archive.write_bytes(_zip({member: "evil", "models/ok.txt": "ok"}))
    with pytest.raises(dl.DownloadError, match=r"refusing to unpack .*x_models\.zip: unsafe"):
        dl.unpack(archive, tmp_path / "ds" / "x")
    assert not (tmp_path / "ds").exists() and not (tmp_path / "evil.txt").exists()
    assert archive.exists(), "a refused archive is kept for inspection"


def test_unknown_part_is_named(tmp_path):
    with pytest.raises(ValueError, match=r"unknown part\(s\) \['train_real'\] for 'lm'"):
        dl.download_bop("lm", tmp_path, parts=["train_real"], progress=False)


# --- issue 12: models only ---------------------------------------------------------------------

def _serve_models(server, ds, info=True):
    for d, part in dl.PLANS[ds]:
        entries = {f"{part}/info.txt": part}
        if part == "models":
            entries = {"models/obj_000001.ply": "ply\n", "models/models_eval/obj_000001.ply": "ply\n"}
            if info:
                entries["models/models_info.json"] = '{"1": {"diameter": 100.0}}'
        server.files[f"/{d}/{d}_{part}.zip"] = _zip(entries)


@pytest.mark.parametrize("ds, home", [("tudl", "tudl"), ("lm", "lm"), ("lmo", "lm")])
def test_download_bop_models_fetches_only_the_models(server, tmp_path, ds, home):
    _serve_models(server, ds)
    models = dl.download_bop_models(ds, tmp_path, base_url=server.url, progress=False)
    assert models == tmp_path.resolve() / home / "models"
    assert (models / "obj_000001.ply").exists() and (models / "models_info.json").exists()
    assert server.log == [(f"/{home}/{home}_models.zip", None)]
    assert sorted(p.name for p in tmp_path.iterdir()) == [home], "no other part, no archive"


def test_download_bop_models_names_a_models_zip_without_info(server, tmp_path):
    _serve_models(server, "lmo", info=False)
    with pytest.raises(dl.DownloadError, match=r"lm_models\.zip gave no models_info\.json in"):
        dl.download_bop_models("lmo", tmp_path, base_url=server.url, progress=False)


@pytest.fixture
def download_cli(load_script):
    """``data_scripts/download_bop.py``, the command a user runs."""
    return load_script("data_scripts/download_bop.py")


def test_cli_models_only(server, tmp_path, capsys, download_cli):
    _serve_models(server, "tudl")
    download_cli.main(["--dataset", "tudl", "--root", str(tmp_path), "--quiet", "--models-only",
                 "--base-url", server.url])
    assert capsys.readouterr().out.strip() == str(tmp_path.resolve() / "tudl/models")
    assert [p for p, _ in server.log] == ["/tudl/tudl_models.zip"]


def test_cli_models_only_excludes_parts(tmp_path, capsys, download_cli):
    with pytest.raises(SystemExit):
        download_cli.main(["--dataset", "tudl", "--root", str(tmp_path), "--models-only",
                     "--parts", "base"])
    assert "not allowed with argument" in capsys.readouterr().err


# --- issue 35: missing models arrive by themselves, once, checked --------------------------------

@pytest.fixture
def no_models_here(server, tmp_path, monkeypatch):
    """A new user's machine: no MINIREG_BOP_MODELS, an empty data folder, the mirror at ``server``."""
    from minireg.data import models

    monkeypatch.delenv(models.ENV_VAR, raising=False)
    monkeypatch.setenv("MINIREG_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv(models.URL_ENV_VAR, server.url)
    monkeypatch.setattr(models, "_failed_fetches", {})
    return models


def test_missing_models_are_fetched_once_and_checked(server, no_models_here, tmp_path, capsys,
                                                     bop_models):
    real = bop_models["tudl"]
    server.files["/tudl/tudl_models.zip"] = _zip(
        {f"models/{p.name}": p.read_bytes() for p in real.iterdir()})
    models = no_models_here.bop_models_dir("tudl")
    assert models == (tmp_path / "data/tudl/models").resolve()
    assert "fetching the BOP object models of 'tudl' (about 6.5 MB" in capsys.readouterr().err
    assert no_models_here.bop_models_dir("tudl") == models
    assert server.log == [("/tudl/tudl_models.zip", None)], "fetched once"
    assert (models / "obj_000002.ply").read_bytes() == (real / "obj_000002.ply").read_bytes()


def test_fetched_models_that_are_not_bops_are_refused(server, no_models_here, tmp_path):
    _serve_models(server, "tudl")  # a models_info.json and a one-line obj_000001.ply
    with pytest.raises(FileNotFoundError, match=r"fetching them failed: the fetched models in "
                       r".*are not BOP's: models_info.json has another SHA-256; obj_000001.ply "
                       r"has another SHA-256; obj_000002.ply missing"):
        no_models_here.bop_models_dir("tudl")
    models = tmp_path / "data/tudl/models"
    assert not (models / "obj_000001.ply").exists(), "a file that is not BOP's is deleted"
    assert not (models.parent / ".tudl_models.zip.unpacked").exists(), "a rerun fetches again"
    with pytest.raises(FileNotFoundError, match="are not BOP's"):
        no_models_here.bop_models_dir("tudl")
    assert len(server.log) == 1, "a failed fetch is not tried again in the same process"


def test_offline_lookup_says_the_fetch_failed_and_what_to_do(no_models_here, monkeypatch):
    monkeypatch.setenv(no_models_here.URL_ENV_VAR, f"http://127.0.0.1:{_closed_port()}")
    with pytest.raises(FileNotFoundError, match=r"no BOP models for 'lmo' \(models of 'lm'\).*"
                       r"fetching them failed: could not reach .*lm_models.zip.*"
                       r"download_bop.py --dataset lm --models-only.*MINIREG_BOP_MODELS"):
        no_models_here.bop_models_dir("lmo")


def test_given_models_folder_is_never_fetched_for(server, no_models_here, tmp_path, monkeypatch):
    monkeypatch.setenv(no_models_here.ENV_VAR, str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        no_models_here.bop_models_dir("tudl")
    with pytest.raises(FileNotFoundError, match="elsewhere"):
        no_models_here.bop_models_dir("tudl", tmp_path / "elsewhere")
    assert server.log == []
