"""The recorder service: subscribes to the whole cell and writes a rerun recording (.rrd)."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import rerun as rr

from common.service import APPLICATION_ID, RECORDING_ID_ENV, RUN_DIR_ENV, Service, run_service
from proto import topics
from services.recorder.config import PORTS, Config
from services.recorder.core import RerunLogger


def default_out(config_out: str) -> Path:
    if config_out:
        return Path(config_out)
    return Path(os.environ.get(RUN_DIR_ENV, ".")) / "recording.rrd"


def open_recording(out: Path, recording_id: str = "") -> rr.RecordingStream:
    rec_id = recording_id or os.environ.get(RECORDING_ID_ENV) or str(uuid.uuid4())
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=rec_id)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(out))
    return rec


class Recorder(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        self.out = default_out(self.config.out)
        self.rec = open_recording(self.out, self.config.recording_id)
        self.logger = RerunLogger(self.rec, self.config.image_rate_hz)
        self.detail = f"recording to {self.out}"

    def activate(self) -> None:
        key_expr = self.input_key("all") or topics.cell_pattern(self.cell)
        self.sub = self.bus.subscribe(key_expr, None, callback=self.logger.log, history=True)
        self.log.info("recording %s to %s", key_expr, self.out)

    def deactivate(self) -> None:
        self.sub.close()

    def shutdown(self) -> None:
        self.logger.flush()
        self.rec.disconnect()
        self.log.info("wrote %s (%d messages logged)", self.out, self.logger.logged)


def main(argv: list[str] | None = None) -> int:
    return run_service(Recorder, argv)


if __name__ == "__main__":
    raise SystemExit(main())
