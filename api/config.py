"""Settings of the control-center service, read from the environment and ``.env``.

Every variable has the prefix ``SWARMPLAN_`` (``SWARMPLAN_DATABASE_URL``, ``SWARMPLAN_API_KEYS``,
...); ``.env.example`` at the repository root lists them all with their defaults. Values are
typed and validated when the service starts: a bad one stops it with a message that names the
variable and the fix.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from sim.geo import DEFAULT_ORIGIN
from sim.mavlink_enums import Firmware  # the one Firmware (re-exported: api.config.Firmware)

__all__ = ["Firmware", "Settings", "get_settings"]


class Settings(BaseSettings):
    """The service's configuration (one field per ``SWARMPLAN_*`` variable)."""

    model_config = SettingsConfigDict(
        env_prefix="SWARMPLAN_",
        env_file=".env",
        env_file_encoding="utf-8",
        extra="ignore",
        hide_input_in_errors=True,  # a bad SWARMPLAN_API_KEYS must not print the keys
    )

    host: str = Field("127.0.0.1", description="address the HTTP server binds")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0: any free port)")
    mavlink_url: str = Field(
        "udpin://127.0.0.1:14550",
        description="where the ground station listens for vehicles (udpin://, udpout://, tcpout://, serial://); "
        "loopback by default: give udpin://0.0.0.0:14550 to take vehicles from other machines",
    )
    vehicles: Annotated[list[int], NoDecode] = Field(
        default_factory=list,
        description="allow-list of vehicle system ids, e.g. 1,2,3 or 1-10 (empty: any vehicle); each admitted "
        "vehicle is pinned to the address of its first heartbeat",
    )
    mavlink_signing: Literal["auto", "on", "off"] = Field(
        "auto",
        description="MAVLink 2 signing. auto: on with SWARMPLAN_SIGNING_KEY_FILE, and on with a generated key "
        "(mode 0600, beside the database) when the built-in emulator runs; on: always (a key is generated if no "
        "file is given: load it into the autopilots); off: unsigned, e.g. real autopilots without a key",
    )
    database_url: str = Field(
        "sqlite:///swarmplan.db",
        description="SQLAlchemy URL: sqlite:///PATH (default ./swarmplan.db) or postgresql+psycopg://USER:PW@HOST/DB",
    )
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="comma-separated keys accepted as 'Authorization: Bearer KEY' (every change, and every read "
        "unless SWARMPLAN_PUBLIC_READS); empty: one random key is made at start and printed once, never logged",
    )
    planner: str = Field(
        "pomo", description="default planner of new missions (swarmplan plan --algo names)"
    )
    fallback_planner: str = Field(
        "greedy",
        description="planner used when the default one cannot be loaded (missing checkpoint)",
    )
    policy_checkpoint: Path | None = Field(
        None, description="checkpoint of the learned planner (default: the shipped one)"
    )
    emulate: int = Field(
        0, ge=0, le=255, description="start the built-in emulator with this many vehicles (0: none)"
    )
    emulator_speedup: float = Field(
        1.0, gt=0, le=1000, description="simulated seconds per wall second of the emulator"
    )
    emulator_telemetry_hz: float = Field(
        10.0, gt=0, le=100, description="position telemetry rate of emulated vehicles"
    )
    emulator_recharge_s: float | None = Field(
        60.0,
        ge=0,
        description="simulated seconds a low-battery emulated vehicle recharges before rejoining (unset: never)",
    )
    emulator_recharge_on_land: bool = Field(
        False,
        description="the built-in emulator swaps a vehicle's battery for a full one whenever it is "
        "on the ground and disarmed (demos); otherwise POST /vehicles/{sysid}/recharge does",
    )
    home_lat: float = Field(
        DEFAULT_ORIGIN.lat_deg,
        ge=-90,
        le=90,
        description="latitude of the area origin (south-west corner) and of the emulator's home",
    )
    home_lon: float = Field(
        DEFAULT_ORIGIN.lon_deg,
        ge=-180,
        le=180,
        description="longitude of the area origin and of the emulator's home",
    )
    firmware: Firmware = Field(
        Firmware.PX4,
        description="mission conventions: px4 (items from seq 0) or ardupilot (seq 0 is home)",
    )
    kinematics: Literal["point", "firmware"] = Field(
        "point",
        description="point: the paper's point mass; firmware: the planners time a move as a copter flying the "
        "firmware's default speed, acceleration, climb and acceptance radius, and the built-in emulator flies so "
        "(docs/model.md, item 20)",
    )
    max_distance_from_home_m: float = Field(
        5000.0,
        gt=0,
        le=1_000_000,
        description="refuse a mission item farther than this from its vehicle (m)",
    )
    fence_margin_m: float = Field(
        50.0,
        ge=0,
        le=10_000,
        description="a mission item may lie this far outside the area's outline (m)",
    )
    upload_fence: bool = Field(
        True,
        description="upload the area as an inclusion fence (MAV_MISSION_TYPE_FENCE) with each mission",
    )
    signing_key_file: Path | None = Field(
        None,
        description="file with the MAVLink 2 signing key (64 hex digits, 32 raw bytes or a passphrase); unset: unsigned",
    )
    heartbeat_timeout_s: float = Field(
        3.0, gt=0, le=60, description="a vehicle is lost after this long without a heartbeat"
    )
    reconcile_timeout_s: float = Field(
        5.0, gt=0, le=120, description="how long a restart waits for vehicles to reappear"
    )
    mission_timeout_s: float = Field(
        600.0, gt=0, le=86_400, description="wall-time bound of one mission before it fails"
    )
    plan_timeout_s: float = Field(
        120.0,
        gt=0,
        le=3600,
        description="wall-time bound of one planner call (a new mission, a preview, a replan); "
        "past it the request is refused (422 plan-timeout) and a replan keeps the current plan",
    )
    telemetry_ws_hz: float = Field(
        5.0, gt=0, le=50, description="rate of telemetry frames on the /ws WebSocket"
    )
    tiles_url: str | None = Field(
        None,
        description="map tiles of the dashboard, an XYZ template such as https://tiles.example/{z}/{x}/{y}.png "
        "(unset: no tiles, a plain background with a scale bar and the cursor's coordinates; offline use)",
    )
    public_reads: bool = Field(
        False,
        description="let anyone read missions, plans, vehicles and /ws without a key (default: every route "
        "but /health's status, the page and its assets needs 'Authorization: Bearer KEY')",
    )
    max_body_bytes: int = Field(
        1_048_576,
        ge=1024,
        le=1_073_741_824,
        description="largest request body accepted (bytes); a larger one is a 413 before it is read whole",
    )
    read_cache_bytes: int = Field(
        16 * 1024 * 1024,
        ge=0,
        le=1_073_741_824,
        description="bytes of public views (mission lists and details) the read cache keeps at most "
        "(api.store.read_cache: never stale, least recently used out); 0 turns it off",
    )
    max_plan_size: int = Field(
        50_000,
        ge=1,
        le=100_000_000,
        description="largest planning problem accepted, cells x slots x UAVs (the paper's is 25 x 24 x 4 = 2,400); "
        "a larger mission or preview is a 422 before any planning",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="comma-separated origins allowed to call the API from a browser page elsewhere, e.g. "
        "https://ops.example (empty: no CORS headers, only the service's own page)",
    )
    docs: bool = Field(
        True,
        description="serve the OpenAPI pages /docs and /redoc (swagger-ui is vendored: nothing loads from a CDN)",
    )

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, v: object) -> object:
        if isinstance(v, str):
            return [k.strip() for k in v.split(",") if k.strip()]
        return v

    @field_validator("api_keys")
    @classmethod
    def _check_keys(cls, v: list[str]) -> list[str]:
        for k in v:
            if len(k) < 8:
                raise ValueError("SWARMPLAN_API_KEYS: every key needs at least 8 characters")
        return v

    @field_validator("vehicles", mode="before")
    @classmethod
    def _split_vehicles(cls, v: object) -> object:
        if not isinstance(v, str):
            return v
        out: list[int] = []
        for part in (p.strip() for p in v.split(",")):
            if not part:
                continue
            lo, sep, hi = part.partition("-")
            if not lo.strip().isdigit() or (sep and not hi.strip().isdigit()):
                raise ValueError(
                    f"{part!r} is not a system id or a range; write e.g. 1,2,3 or 1-10"
                )
            a, b = int(lo), int(hi) if sep else int(lo)
            out.extend(range(a, b + 1) if a <= b else range(b, a + 1))
        return out

    @field_validator("vehicles")
    @classmethod
    def _check_vehicles(cls, v: list[int]) -> list[int]:
        bad = sorted({s for s in v if not 1 <= s <= 255})
        if bad:
            raise ValueError(f"{bad} outside 1..255; vehicle system ids are 1..255")
        return sorted(set(v))

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, v: object) -> object:
        if isinstance(v, str):
            return [o.strip().rstrip("/") for o in v.split(",") if o.strip()]
        return v

    @field_validator("cors_origins")
    @classmethod
    def _check_origins(cls, v: list[str]) -> list[str]:
        for o in v:
            if o != "*" and not o.startswith(("http://", "https://")):
                raise ValueError(
                    f"SWARMPLAN_CORS_ORIGINS: {o!r} is not an origin; write e.g. https://ops.example"
                )
        return v

    @field_validator("tiles_url", mode="before")
    @classmethod
    def _tiles(cls, v: object) -> object:
        if isinstance(v, str):
            v = v.strip() or None
        if isinstance(v, str):
            if not (v.startswith(("http://", "https://", "/"))):
                raise ValueError(
                    "SWARMPLAN_TILES_URL: give an http(s):// URL or a path on this server, e.g. "
                    "https://tiles.example/{z}/{x}/{y}.png"
                )
            missing = [k for k in ("{z}", "{x}", "{y}") if k not in v]
            if missing:
                raise ValueError(
                    f"SWARMPLAN_TILES_URL: the template lacks {', '.join(missing)}; write it as "
                    "https://tiles.example/{z}/{x}/{y}.png"
                )
        return v

    def signing_key(self) -> bytes | None:
        """The 32-byte signing key from :attr:`signing_key_file` (never logged): 64 hex digits,
        32 raw bytes, or a passphrase hashed with SHA-256 -- read exactly as ``swarmplan emulate
        --signing-key`` reads it, so one file serves both ends."""
        if self.signing_key_file is None:
            return None
        from sim.emulator.wire import load_signing_key

        return load_signing_key(self.signing_key_file)


def get_settings() -> Settings:
    return Settings()
