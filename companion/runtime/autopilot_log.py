"""The autopilot's own flight log, downloaded after landing with MAVSDK's LogFiles plugin.

A non-real-time job, run by ``companion run`` once the flight is over (the control path
stays on pymavlink): with ``devices.autopilot.log_download_url`` set (a second MAVLink
endpoint of the autopilot, e.g. one more mavlink-router endpoint), MAVSDK connects there,
lists the logs (LOG_REQUEST_LIST / LOG_ENTRY) and downloads the newest (LOG_REQUEST_DATA /
LOG_DATA) next to flight.mcap as ``autopilot-<id>.log`` (PX4 writes ULog, ArduPilot
DataFlash .bin; the bytes are kept as they come). Needs the ``mavsdk`` package (the
``mavsdk`` or ``test`` extra).
"""

from __future__ import annotations

import asyncio
from pathlib import Path


class AutopilotLogError(Exception):
    """The log could not be downloaded (no autopilot, no log, mavsdk missing, a timeout)."""


async def download_newest_log(url: str, out_dir: Path, timeout_s: float = 60.0) -> Path:
    """Download the autopilot's newest log over ``url`` (a MAVSDK connection URL such as
    ``udpout://127.0.0.1:14551``) into ``out_dir``; returns its path."""
    try:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.log_files import LogFilesAsync
    except (ImportError, OSError) as err:
        raise AutopilotLogError(f"mavsdk is not available ({err}): pip install 'aerial-companion[mavsdk]'") \
            from err
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=min(timeout_s, 20.0))
        if system is None:
            raise AutopilotLogError(f"no autopilot answered on {url}")
        files = LogFilesAsync(system)
        try:
            entries = await asyncio.wait_for(files.get_entries(), timeout_s)
            if not entries:
                raise AutopilotLogError("the autopilot has no log")
            newest = max(entries, key=lambda e: e.id)
            path = out_dir / f"autopilot-{newest.id}.log"

            async def fetch() -> None:
                async for _result, _progress in files.download_log_file(newest, str(path)):
                    pass

            await asyncio.wait_for(fetch(), timeout_s)
        except TimeoutError:
            raise AutopilotLogError(f"log download over {url} took longer than {timeout_s:g} s") from None
        except AutopilotLogError:
            raise
        except Exception as err:  # mavsdk's LogFilesError and the like
            raise AutopilotLogError(f"log download failed: {err}") from err
        finally:
            files.destroy()
    return path
