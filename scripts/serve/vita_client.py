"""A client for `vita serve`, standard library only (Python 3.8+).

    from vita_client import VitaClient

    client = VitaClient("http://127.0.0.1:8080")          # token=... if the server has --token
    with client.episode("put the red block in the bowl") as episode:
        for frame in frames:                               # JPEG/PNG bytes, or an H x W x 3 uint8 array
            out = episode.frame(frame)                     # {"episode", "t", "value", "delta"}
            reward = out["delta"]

    # Vectorized envs: every episode's next frame in one request.
    results = client.batch([(episode_a, frame_a), (episode_b, frame_b)])

Errors from the server raise VitaError with its status and message; a full queue (429) is
retried a few times with a short back-off first.
"""

import base64
import json
import struct
import time
import urllib.error
import urllib.request
import zlib

__all__ = ["VitaClient", "Episode", "VitaError", "png_bytes"]


class VitaError(Exception):
    """An error answer of the server: `status` (HTTP) and `message` (what is wrong); `status`
    is None when no answer came (server unreachable, connection lost, timeout): then a frame
    may or may not have been applied, and the next answer's `t` tells."""

    def __init__(self, status, message):
        super().__init__(f"{status}: {message}")
        self.status = status
        self.message = message


def png_bytes(rgb, height, width):
    """Encodes `height x width` RGB bytes (row-major, 3 per pixel) as a PNG."""
    if len(rgb) != height * width * 3:
        raise ValueError(f"{len(rgb)} bytes are not {height} x {width} x 3")
    rows = b"".join(b"\x00" + bytes(rgb[r * width * 3:(r + 1) * width * 3]) for r in range(height))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows, 1)) + chunk(b"IEND", b"")


def _image_bytes(image):
    """JPEG/PNG bytes as they are; an H x W x 3 uint8 array (NumPy) as a PNG."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        return bytes(image)
    shape = getattr(image, "shape", None)
    if shape is not None:
        if len(shape) != 3 or shape[2] != 3 or str(getattr(image, "dtype", "uint8")) != "uint8":
            raise ValueError(f"an image array must be H x W x 3 uint8, not {shape} {getattr(image, 'dtype', '')}")
        return png_bytes(image.tobytes(), shape[0], shape[1])
    raise TypeError("a frame is JPEG/PNG bytes or an H x W x 3 uint8 array")


class VitaClient:
    """A `vita serve` at `url`."""

    def __init__(self, url="http://127.0.0.1:8080", token=None, timeout=60.0, retries=5):
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout
        self.retries = retries

    def _request(self, method, path, body=None, content_type="application/json"):
        if isinstance(body, (dict, list)):
            body = json.dumps(body).encode()
        headers = {"Content-Type": content_type}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        for attempt in range(self.retries + 1):
            request = urllib.request.Request(self.url + path, data=body, method=method, headers=headers)
            try:
                with urllib.request.urlopen(request, timeout=self.timeout) as response:
                    text = response.read().decode()
                    return json.loads(text) if response.headers.get_content_type() == "application/json" else text
            except urllib.error.HTTPError as e:
                text = e.read().decode(errors="replace")
                try:
                    message = json.loads(text)["error"]["message"]
                except (ValueError, KeyError, TypeError):
                    message = text
                # A full queue passes; the episode limit does not.
                if e.code == 429 and "queue is full" in message and attempt < self.retries:
                    time.sleep(0.05 * 2 ** attempt)
                    continue
                raise VitaError(e.code, message) from None
            except (urllib.error.URLError, OSError) as e:
                raise VitaError(None, f"no answer from {self.url}: {getattr(e, 'reason', e)}") from None

    def health(self):
        """`GET /healthz`: the method, mode, encoder, limits and counts."""
        return self._request("GET", "/healthz")

    def metrics(self):
        """`GET /metrics` (Prometheus text)."""
        return self._request("GET", "/metrics")

    def episode(self, task, text_embedding=None):
        """Opens an episode for `task` (or its text embedding, for a server without an encoder)."""
        body = {"task": task}
        if text_embedding is not None:
            body["text_embedding"] = [float(x) for x in text_embedding]
        info = self._request("POST", "/v1/episodes", body)
        return Episode(self, info["id"], info["task"])

    def batch(self, frames):
        """Many episodes' next frames in one request: `[(episode, frame), ...]` where a frame
        is an image (as `Episode.frame` takes) or `{"embedding": [...]}`. Returns one result per
        frame, in order: a value dict, or `{"episode", "error": {"status", "message"}}`."""
        items = []
        for episode, frame in frames:
            item = {"episode": episode.id if isinstance(episode, Episode) else int(episode)}
            if isinstance(frame, dict):
                item["embedding"] = [float(x) for x in frame["embedding"]]
            else:
                item["image_b64"] = base64.b64encode(_image_bytes(frame)).decode()
            items.append(item)
        return self._request("POST", "/v1/frames:batch", {"frames": items})["results"]


class Episode:
    """One episode on the server; its fast weights live there."""

    def __init__(self, client, id, task):
        self.client, self.id, self.task = client, id, task

    def frame(self, image=None, embedding=None):
        """The value of the next frame: an image (JPEG/PNG bytes or an H x W x 3 uint8 array),
        or `embedding=[...]`. Returns `{"episode", "t", "value", "delta"}`."""
        path = f"/v1/episodes/{self.id}/frames"
        if embedding is not None:
            return self.client._request("POST", path, {"embedding": [float(x) for x in embedding]})
        return self.client._request("POST", path, _image_bytes(image), "application/octet-stream")

    def reset(self):
        """Back to the first frame (the task stays)."""
        return self.client._request("POST", f"/v1/episodes/{self.id}/reset", {})

    def close(self):
        """Deletes the episode on the server."""
        return self.client._request("DELETE", f"/v1/episodes/{self.id}")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:
            self.close()
        except VitaError:
            pass
