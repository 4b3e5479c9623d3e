"""The artefact store: one folder per job on a filesystem volume that the gateway and every worker mount.

  <artifact_dir>/<job id>/inputs/   image.<ext>, mask.png, depth.<ext>, request.json (the ExtractionSpec)
  <artifact_dir>/<job id>/result.zip
  <artifact_dir>/<job id>/maps/     albedo.png, normal.png, roughness.png, height.png, ao.png, rectified.png

Inputs appear all at once (written into a staging folder, then renamed), and every output file is written to a
temporary name and renamed, so nobody ever reads half a job. Results never go through the broker.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

from service.jobs.record import is_job_id
from service.schemas import MAP_NAMES, ExtractionSpec

# errno values of a volume that refuses writes (full, read-only after an I/O error, over quota, failing, denied): the
# deployment's fault, told to clients as such (a 503, a job error naming the volume), never as a bug of theirs.
VOLUME_REFUSALS = frozenset({errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EIO, errno.EACCES, errno.EPERM})


def refused_by_volume(error: BaseException) -> bool:
    return isinstance(error, OSError) and error.errno in VOLUME_REFUSALS


def write_atomically(target: Path, data: bytes) -> None:
    """Write bytes to a temporary file beside `target`, fsync, rename over it."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class ArtifactStore:
    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    def job_dir(self, job_id: str) -> Path:
        if not is_job_id(job_id):  # never let a path component through that is not one of our ids
            raise ValueError(f"not a job id: {job_id!r}")
        return self.root / job_id

    def inputs_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "inputs"

    def result_zip(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "result.zip"

    def map_png(self, job_id: str, name: str) -> Path:
        if name not in MAP_NAMES:
            raise ValueError(f"not a map name: {name!r}")
        return self.job_dir(job_id) / "maps" / f"{name}.png"

    def write_inputs(self, job_id: str, files: dict[str, bytes], spec: ExtractionSpec) -> None:
        """Create the job's folder with its inputs in one rename; nothing is visible until all is written."""
        self.root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".staging-{job_id}-", dir=self.root))
        try:
            inputs = staging / "inputs"
            inputs.mkdir()
            for name, data in files.items():
                (inputs / name).write_bytes(data)
            (inputs / "request.json").write_text(spec.model_dump_json(indent=1))
            os.replace(staging, self.job_dir(job_id))
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise

    def read_spec(self, job_id: str) -> ExtractionSpec:
        return ExtractionSpec.model_validate_json((self.inputs_dir(job_id) / "request.json").read_text())

    def publish_result(self, job_id: str, zip_path: Path) -> None:
        """Copy the map previews out of a finished zip (the same bytes), then move the zip into place last, so
        `result.zip` existing means everything is there."""
        with zipfile.ZipFile(zip_path) as zf:
            names = set(zf.namelist())
            for name in MAP_NAMES:
                if f"{name}.png" in names:
                    write_atomically(self.map_png(job_id, name), zf.read(f"{name}.png"))
        os.replace(zip_path, self.result_zip(job_id))

    def scratch_zip(self, job_id: str) -> Path:
        """A temporary name inside the job's folder where a worker builds the zip."""
        return self.job_dir(job_id) / f".result-{os.getpid()}.zip.tmp"

    def remove(self, job_id: str) -> None:
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

    def exists(self, job_id: str) -> bool:
        return self.job_dir(job_id).is_dir()

    def job_ids(self) -> list[str]:
        """Every job folder on the volume (for tests and the sweep of orphans)."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and is_job_id(p.name))
