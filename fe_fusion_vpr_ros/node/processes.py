"""Child processes of the ROS side (``vpr_node``, ``play``) with their output collected, for demos and tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['ChildProcess', 'ProcessStartError', 'node_command']

_EMPTY = "''"  # rcl refuses `-p name:=`; the YAML '' is the empty string


class ProcessStartError(FeFusionVprError):
    """A child process did not log what it should have within its time."""


def node_command(parameters: Mapping[str, object]) -> list[str]:
    """``python -m fe_fusion_vpr_ros.node.vpr_node --ros-args -p name:=value ...`` for this interpreter."""
    overrides = [item for name, value in parameters.items()
                 for item in ('-p', f'{name}:={_EMPTY if value == "" else value}')]
    return [sys.executable, '-u', '-m', 'fe_fusion_vpr_ros.node.vpr_node', '--ros-args', *overrides]


class ChildProcess:
    """A child process whose merged stdout and stderr a thread collects (and echoes, with ``echo``)."""

    def __init__(self, name: str, argv: list[str], env: Mapping[str, str] | None = None, *,
                 echo: bool = False) -> None:
        self.name = name
        self.process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                        env=dict(env) if env is not None else dict(os.environ))
        self.lines: list[str] = []

        def read() -> None:
            for line in self.process.stdout:
                self.lines.append(line)
                if echo:
                    print(f'  [{name}] {line.rstrip()}', flush=True)

        self._reader = threading.Thread(target=read, name=f'{name}-output', daemon=True)
        self._reader.start()

    @property
    def output(self) -> str:
        return ''.join(self.lines)

    def wait_for(self, text: str, timeout_s: float) -> None:
        """Return once the process has logged ``text``; :class:`ProcessStartError` if it does not in time."""
        deadline = time.monotonic() + timeout_s
        while text not in self.output and time.monotonic() < deadline and self.process.poll() is None:
            time.sleep(0.05)
        if text not in self.output:
            msg = f'{self.name} did not log {text!r} within {timeout_s:g} s:\n{self.output[-3000:]}'
            raise ProcessStartError(msg)

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGINT (a ROS node's normal stop), then SIGKILL after ``timeout_s``; returns the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()
        finally:
            self._reader.join(5)
