"""The zenoh localization service (protocol: docs/PROTOCOL.md).

Importable entry points (the CLIs ``pureacl serve|replay|echo`` are thin shims over them):

- :func:`service.settings.load_service_config` (path, overrides, update) -> conf
- :func:`service.server.run_service` (conf, stop_event, ready_event=None, localizer_factory=None,
  engine_factory=None) -> final status; :class:`service.server.Service` (context manager)
- :func:`service.replay.replay_drive` (dataset, drive=None, rate=1.0, session_conf=None, ...) -> ReplayStats
- :func:`service.echo.collect_poses`, :class:`service.echo.PoseCollector`, :func:`service.echo.write_tum`,
  :func:`service.echo.query_json` (status / trajectory queryables)
- :func:`service.offline.process_drive` (the same processing without zenoh)
- :func:`service.factories.build_processor` (one vehicle's processor, as both of the above build it)
- :func:`service.zconf.client_conf` / :func:`service.zconf.make_zenoh_config`

Nothing is imported here, so ``import service`` stays light.
"""
