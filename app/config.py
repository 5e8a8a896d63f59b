"""Settings read from `PITWATCH_*` environment variables."""

from __future__ import annotations

import ipaddress
import re
from functools import lru_cache
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Process-wide configuration; every field maps to `PITWATCH_<NAME>`."""

    # errors never echo what was given: a URL may carry a password
    model_config = SettingsConfigDict(
        env_prefix="PITWATCH_", extra="ignore", hide_input_in_errors=True
    )

    data_dir: Path = Field(
        default=Path("./pitwatch-data"), description="where the SQLite file lives"
    )
    database_url: str | None = Field(
        default=None, description="SQLAlchemy URL; SQLite in data_dir if unset"
    )
    host: str = "127.0.0.1"
    port: int = 8000
    trusted_proxies: str = Field(
        default="",
        description="comma-separated proxy IPs/CIDRs whose X-Forwarded-For is believed; "
        "empty: none",
    )
    db_wait_s: float = Field(
        default=60.0, ge=0, description="how long serve waits for the database at start"
    )

    @field_validator("trusted_proxies")
    @classmethod
    def _proxies_are_networks(cls, v: str) -> str:
        """Each item an IP address or CIDR network, normalised (`10.0.0.0/8,::1/128`)."""
        nets = []
        for item in (i.strip() for i in v.split(",")):
            if item:
                try:
                    nets.append(str(ipaddress.ip_network(item, strict=False)))
                except ValueError as exc:
                    raise ValueError(f"not an IP address or CIDR network: {item!r}") from exc
        return ",".join(nets)

    max_json_bytes: int = Field(
        default=1_048_576, ge=1024, description="largest JSON body accepted"
    )
    max_upload_bytes: int = Field(
        default=200 * 1_048_576, ge=1024, description="largest upload (DEM, licence file) accepted"
    )
    max_frame_bytes: int = Field(
        default=20 * 1_048_576, ge=1024, description="largest camera frame upload accepted"
    )
    max_concurrent_uploads: int = Field(
        default=4, ge=1, le=1000, description="uploads one process takes at once (503 past it)"
    )
    max_image_pixels: int = Field(
        default=50_000_000,
        ge=1,
        description="largest frame or calibration image, width x height as its header declares",
    )
    max_dem_cells: int = Field(
        default=100_000_000,
        ge=1,
        description="largest DEM upload (10000 x 10000 fits), cells as its header declares",
    )
    max_dem_upload_bytes: int = Field(
        default=1_073_741_824, ge=1024, description="largest DEM file upload accepted"
    )
    dem_cache_mb: int = Field(
        default=1024, ge=1, description="bytes of DEM blobs and windows one process keeps (MiB)"
    )
    terrain_max_cells: int = Field(
        default=4_000_000,
        ge=10_000,
        description="most cells of a camera window's composite of a DEM and its survey patches",
    )
    bootstrap_admin_key: str | None = Field(
        default=None, description="accepted as an admin API key"
    )
    session_ttl_s: int = Field(default=12 * 3600, ge=60)
    cookie_secure: bool = False
    login_max_failures: int = Field(
        default=5, ge=1, description="failed logins per user and address before the delay"
    )
    login_window_s: int = Field(default=900, ge=1)
    login_delay_s: float = Field(
        default=30.0, gt=0, description="wait after the limit; doubles with each further failure"
    )
    login_user_max_failures: int = Field(
        default=50, ge=1, description="failed logins per user per window, from all addresses"
    )
    login_ip_max_failures: int = Field(
        default=20, ge=1, description="failed logins per address per window, for all users"
    )
    datum_max_error_m: float = Field(
        default=5.0,
        gt=0,
        le=1000,
        description="largest stated error of a datum transformation to WGS84 that is accepted",
    )
    max_page_size: int = 500
    # detections, tracks and alarms (DESIGN.md §6)
    mining_classes: str = Field(
        default="excavator,bulldozer,loader,drill",
        description="comma-separated classes that count as mining equipment",
    )
    physics_gate: bool = Field(
        default=True,
        description="a detection whose metric size or speed is implausible raises no alarm",
    )
    physics_priors: str | None = Field(
        default=None,
        description='JSON overrides of the class priors, e.g. {"excavator": {"max_speed_mps": 2}}',
    )
    alarm_inertia: int = Field(default=3, ge=1, le=1000, description="consecutive detections")
    alarm_min_dwell_s: float = Field(default=10.0, ge=0, description="seconds held")
    episode_timeout_s: float = Field(default=300.0, gt=0, description="unseen this long: ended")
    track_gate_m: float = Field(default=30.0, gt=0, description="server tracking distance gate")
    track_gate_s: float = Field(default=60.0, gt=0, description="server tracking time gate")
    fusion_max_skew_s: float = Field(
        default=2.0, ge=0, le=60, description="cameras' capture times this close: one moment"
    )
    fusion_gate_chi2: float = Field(
        default=13.8, gt=0, description="Mahalanobis gate (squared) pairing two cameras' positions"
    )
    fusion_min_angle_deg: float = Field(
        default=5.0, ge=0, le=90, description="rays meeting at a narrower angle are not fused"
    )
    fusion_terrain_change_m: float = Field(
        default=30.0, ge=0, description="ground dug or filled since the DEM, allowed when pairing"
    )
    fusion_speed_mps: float = Field(
        default=5.0, ge=0, description="how fast a machine may drive between two cameras' frames"
    )
    frame_ttl_s: float = Field(default=86400.0, gt=0, description="non-evidence frames expire")
    evidence_window_s: float = Field(default=30.0, ge=0, description="frame-to-detection gap")
    max_future_s: float = Field(default=300.0, ge=0, description="captured_at ahead of now")
    incident_gap_s: float = Field(
        default=900.0, ge=0, description="episodes of a mine this close in time: one incident"
    )
    incident_escalate_m: float = Field(
        default=50.0, gt=0, description="further outside than at the last alert: alert again"
    )
    resolve_undo_s: float = Field(
        default=10.0, gt=0, le=3600, description="seconds in which a resolver may undo it"
    )

    # camera head commands ("look there", patrols: app/services/commands.py)
    command_min_interval_s: float = Field(
        default=2.0, ge=0, le=3600, description="a camera is moved at most this often"
    )
    command_ttl_s: float = Field(
        default=60.0, gt=0, le=86400, description="a command not taken this long expires"
    )
    command_lease_s: float = Field(
        default=120.0, gt=0, le=86400, description="a command taken, unreported this long: lost"
    )
    max_command_polls: int = Field(default=500, ge=1, description="long-polls per process")
    max_command_polls_per_principal: int = Field(
        default=50, ge=1, description="long-polls per API key, per process"
    )
    look_resume_after_s: float = Field(
        default=300.0, ge=0, le=86400, description="a patrolling camera returns after this"
    )

    # live event streams (SSE)
    max_event_streams: int = Field(default=500, ge=1, description="open streams per process")
    max_event_streams_per_principal: int = Field(
        default=20, ge=1, description="open streams per user or API key, per process"
    )
    event_replay_window_s: float = Field(
        default=900.0, gt=0, le=86400, description="seconds of events kept for Last-Event-ID"
    )
    event_replay_max: int = Field(default=10000, ge=100, description="events replayed at once")
    event_recheck_s: float = Field(
        default=60.0, gt=0, description="a stream re-checks its credentials this often"
    )

    # live video (MJPEG relay, app/services/live.py)
    max_live_viewers: int = Field(default=100, ge=1, description="live video viewers per process")
    max_live_viewers_per_principal: int = Field(
        default=8, ge=1, description="live video viewers per user or API key, per process"
    )
    live_grace_s: float = Field(
        default=10.0, ge=0, le=3600, description="a live source stays open this long unwatched"
    )
    live_write_timeout_s: float = Field(
        default=15.0,
        gt=0,
        le=600,
        description="a live video viewer that takes no part for this long is dropped",
    )

    # webhooks (DESIGN.md §8)
    run_worker: bool = Field(default=True, description="deliver webhooks inside serve")
    webhook_allow_private: bool = Field(
        default=False, description="allow webhook URLs on loopback, link-local, private nets"
    )
    webhook_poll_s: float = Field(default=1.0, gt=0, le=60)
    webhook_timeout_s: float = Field(
        default=15.0, gt=0, le=120, description="total deadline of one delivery attempt"
    )
    webhook_concurrency: int = Field(
        default=8, ge=1, le=64, description="delivery attempts in flight per worker"
    )
    webhook_endpoint_concurrency: int = Field(
        default=2, ge=1, le=16, description="of which at most this many to one endpoint"
    )
    webhook_retry_schedule_s: str | None = Field(
        default=None, description="comma-separated delays before each attempt (tests)"
    )
    camera_offline_s: float = Field(default=600.0, gt=0, description="silent: camera.offline")

    # GIS, feeds and notification channels (issue 20)
    query_keys: bool = Field(
        default=False,
        description="accept a read-only API key as ?key= on the OGC API and CAP feed, for "
        "clients that cannot send headers (the key then sits in URLs and logs)",
    )
    ogc_detection_days: int = Field(
        default=7, ge=1, le=366, description="the OGC detections collection holds this many days"
    )
    mqtt_url: SecretStr | None = Field(
        default=None,
        description="MQTT broker, mqtt://[user:password@]host[:1883] or mqtts://host[:8883]; "
        "unset: no MQTT",
    )
    mqtt_username: str | None = Field(default=None, description="MQTT login (else the URL's)")
    mqtt_password: SecretStr | None = Field(default=None, description="MQTT password")
    mqtt_ca_file: Path | None = Field(
        default=None, description="CA bundle (PEM) for mqtts://; unset: the system's"
    )
    mqtt_topic_prefix: str = Field(default="pitwatch", description="first level of every topic")
    mqtt_client_id: str | None = Field(
        default=None, description="MQTT client id (the process id is always appended)"
    )
    mqtt_discovery: bool = Field(default=True, description="publish Home Assistant discovery")
    mqtt_discovery_prefix: str = Field(default="homeassistant", description="HA discovery prefix")
    mqtt_resolved_retain_s: float = Field(
        default=86400.0, ge=0, description="a resolved incident's retained topic is cleared after"
    )
    mqtt_tracker_every_s: float = Field(
        default=5.0, gt=0, description="machine positions go to Home Assistant at most this often"
    )
    mqtt_tracker_active_s: float = Field(
        default=600.0, gt=0, description="a machine unseen this long leaves Home Assistant"
    )

    @field_validator("mqtt_url")
    @classmethod
    def _mqtt_url_parses(cls, v: SecretStr | None) -> SecretStr | None:
        """mqtt:// or mqtts:// with a host and a valid port (empty: none)."""
        if v is None or not v.get_secret_value().strip():
            return None
        mqtt_parts(v.get_secret_value())
        return v

    @field_validator("mqtt_topic_prefix")
    @classmethod
    def _topic_prefix(cls, v: str) -> str:
        """One topic level of letters, digits, _ and - (Home Assistant node ids need it)."""
        v = v.strip()
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", v):
            raise ValueError(
                f"PITWATCH_MQTT_TOPIC_PREFIX must be 1-64 of A-Z a-z 0-9 _ - (e.g. pitwatch), "
                f"not {v!r}; two sites on one broker need different prefixes"
            )
        return v

    @field_validator("mqtt_discovery_prefix")
    @classmethod
    def _topic_level(cls, v: str) -> str:
        """A topic prefix without wildcards or empty levels."""
        v = v.strip().strip("/")
        if not v or any(c in v for c in "+#\0") or "//" in v:
            raise ValueError(f"not a usable MQTT topic prefix: {v!r} (e.g. pitwatch)")
        return v

    smtp_host: str | None = Field(
        default=None,
        description="SMTP server for e-mail notifications; unset: no e-mail. Set it (and the "
        "other PITWATCH_SMTP_* settings) in every process, serve and worker alike: a process "
        "without it queues no mail for the incidents it records",
    )
    smtp_port: int = Field(default=587, ge=1, le=65535, description="SMTP port (submission)")
    smtp_username: str | None = Field(default=None, description="SMTP login; unset: no AUTH")
    smtp_password: SecretStr | None = Field(default=None, description="SMTP password")
    smtp_starttls: bool = Field(default=True, description="upgrade with STARTTLS (required)")
    smtp_tls: bool = Field(default=False, description="implicit TLS from the start (port 465)")
    smtp_from: str = Field(
        default="PitWatch <pitwatch@localhost>", description="From: of notification mails"
    )
    smtp_allow_insecure_auth: bool = Field(
        default=False, description="allow the SMTP login without STARTTLS or TLS (clear text)"
    )
    smtp_timeout_s: float = Field(default=30.0, gt=0, le=600, description="SMTP socket timeout")
    smtp_ca_file: Path | None = Field(
        default=None, description="CA bundle to trust for the SMTP server (else the system's)"
    )

    # camera checks: image health and pose error from the picture (issue 17)
    run_checks: bool = Field(default=True, description="check cameras inside serve and worker")
    check_every_s: float = Field(
        default=300.0, ge=1, le=86400, description="at most one check per camera this often"
    )
    drift_threshold_deg: float = Field(
        default=0.1, gt=0, le=10, description="a pose error above this is drift"
    )
    drift_checks: int = Field(
        default=3, ge=1, le=100, description="consecutive checks above it: camera.drifted"
    )
    auto_correct_pose: bool = Field(
        default=False, description="a confident drift measurement makes a new calibration"
    )
    public_url: str | None = Field(default=None, description="base URL in webhook links")
    site_timezone: str | None = Field(
        default=None,
        description="IANA time zone the dashboard shows times in (e.g. Asia/Shanghai); "
        "unset or empty: each browser's own",
    )

    @field_validator("site_timezone")
    @classmethod
    def _zone_is_known(cls, v: str | None) -> str | None:
        """An IANA zone name that zoneinfo knows (empty: none)."""
        v = (v or "").strip()
        if not v:
            return None
        try:
            ZoneInfo(v)
        except (ZoneInfoNotFoundError, ValueError) as exc:
            raise ValueError(f"not an IANA time zone: {v!r} (e.g. Asia/Shanghai)") from exc
        return v

    def site_zone(self) -> ZoneInfo | None:
        """The site's time zone, if one is set."""
        return ZoneInfo(self.site_timezone) if self.site_timezone else None

    tile_layers: str = Field(
        default="OpenStreetMap|https://tile.openstreetmap.org/{z}/{x}/{y}.png|© OpenStreetMap",
        description="dashboard base maps: name|url template|attribution, separated by ;",
    )

    def tile_layer_list(self) -> list[dict[str, str]]:
        """The configured tile layers."""
        out = []
        for item in self.tile_layers.split(";"):
            parts = [p.strip() for p in item.split("|")]
            if len(parts) >= 2 and parts[0] and parts[1].startswith(("http://", "https://")):
                out.append(
                    {
                        "name": parts[0],
                        "url": parts[1],
                        "attribution": parts[2] if len(parts) > 2 else "",
                    }
                )
        return out

    def retry_schedule(self) -> tuple[float, ...] | None:
        """The configured retry delays, if any."""
        if not self.webhook_retry_schedule_s:
            return None
        return tuple(float(x) for x in self.webhook_retry_schedule_s.split(","))

    def mining_class_set(self) -> frozenset[str]:
        """The classes that count as mining equipment."""
        return frozenset(c.strip() for c in self.mining_classes.split(",") if c.strip())

    def resolved_database_url(self) -> str:
        """The database URL to use, defaulting to a SQLite file in the data directory."""
        if self.database_url:
            url = self.database_url
            if url.startswith("postgresql://") or url.startswith("postgres://"):
                url = "postgresql+psycopg://" + url.split("://", 1)[1]
            return url
        self.data_dir.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{(self.data_dir / 'pitwatch.db').resolve()}"


@lru_cache
def get_settings() -> Settings:
    """The settings of this process, read once from the environment."""
    return Settings()


def mqtt_parts(url: str) -> tuple[bool, str, int, str | None, str | None]:
    """(tls, host, port, user, password) of an mqtt:// or mqtts:// URL; ValueError naming
    what is wrong (never the password)."""
    from urllib.parse import unquote, urlsplit

    try:
        u = urlsplit(url.strip())
        port = u.port
    except ValueError as exc:
        raise ValueError("PITWATCH_MQTT_URL: the port is not a number from 1 to 65535") from exc
    if u.scheme not in ("mqtt", "mqtts"):
        raise ValueError(
            f"PITWATCH_MQTT_URL must start with mqtt:// or mqtts://, not {u.scheme or '(none)'}://"
        )
    if not u.hostname:
        raise ValueError("PITWATCH_MQTT_URL has no host (e.g. mqtt://broker.local:1883)")
    if u.path not in ("", "/") or u.query or u.fragment:
        raise ValueError(
            "PITWATCH_MQTT_URL takes no path or query: mqtt://host:port only (a password "
            "with # ? / or @ must be percent-encoded, e.g. # as %23, or set "
            "PITWATCH_MQTT_PASSWORD instead)"
        )
    tls = u.scheme == "mqtts"
    user = unquote(u.username) if u.username else None
    pw = unquote(u.password) if u.password is not None else None
    return tls, u.hostname, port or (8883 if tls else 1883), user, pw
