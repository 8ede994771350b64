"""The deployment files (Dockerfile, deploy/) against the code they start: every image, command, module,
variable, mounted file and the instance config are checked here without Docker, Kubernetes or a network."""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import re
import shlex
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import click
import pytest
import yaml
from dagster import Definitions
from dagster._config import process_config
from dagster._core.instance.config import ConcurrencyConfig
from dagster._core.instance.ref import InstanceRef

from howto3d.runner import POSTGRES_ENV, instance_yaml
from pipeline.settings import DEFAULTS, Settings, resolve_settings
from resources.dask_executor import WORKER_PRELOAD

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
BIN = Path(sys.executable).parent
IMAGE_ROOT = "/app"  # the Dockerfile's WORKDIR: /app/<path> in the image is <path> in the repository
COMPOSE = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
HELM = yaml.safe_load((DEPLOY / "helm-values.yaml").read_text())
DOCKERFILE = (REPO / "Dockerfile").read_text()
TEXT_FILES = [REPO / "Dockerfile", *(DEPLOY / n for n in ("dagster.yaml", "workspace.yaml", "docker-compose.yml",
                                                         "helm-values.yaml", "nginx.conf")),
              REPO / "docs" / "deployment.md"]
EXTERNAL_IMAGES = ("postgres:", "nginx:")  # the only services not built from this repository
PG_DUMMY = {"DAGSTER_PG_HOST": "db.invalid", "DAGSTER_PG_PORT": "6543", "DAGSTER_PG_USERNAME": "someone",
            "DAGSTER_PG_PASSWORD": "not-a-secret", "DAGSTER_PG_DB": "somedb"}
STAGE_LIMITS = yaml.safe_load(instance_yaml(DEFAULTS))["concurrency"]["runs"]["tag_concurrency_limits"]


def _services() -> dict[str, dict]:
    return COMPOSE["services"]


def _built() -> dict[str, dict]:
    return {name: s for name, s in _services().items() if "build" in s}


def _dockerfile_cmd() -> list[str]:
    lines = [line for line in DOCKERFILE.splitlines() if line.startswith("CMD ")]
    assert len(lines) == 1, lines
    return json.loads(lines[0][len("CMD "):])


def _command(service: dict) -> list[str]:
    """What a service runs: its command, else the image's default (the Dockerfile's CMD for a built one)."""
    command = service.get("command")
    if command is None:
        return _dockerfile_cmd() if "build" in service else []
    return shlex.split(command) if isinstance(command, str) else list(command)


def _interpolate(value: object) -> str:
    """Compose's ${VAR:-default} as its default, ${VAR:?message} / ${VAR} as a dummy value."""
    def sub(m: re.Match) -> str:
        return m.group(3) if m.group(2) == ":-" else "dummy"
    return re.sub(r"\$\{([A-Za-z0-9_]+)(?:(:-|:\?)([^}]*))?\}", sub, str(value))


def _env(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: str(v) for k, v in env.items()}


def _mounts(service: dict) -> list[tuple[str, str]]:
    """(source, target) of every volume of a service, short or long syntax."""
    out = []
    for volume in service.get("volumes", []):
        if isinstance(volume, str):
            source, target = volume.split(":")[:2]
        else:
            source, target = volume["source"], volume["target"]
        out.append((source, target))
    return out


def _in_repo(image_path: str) -> Path:
    assert image_path.startswith(IMAGE_ROOT + "/"), image_path
    return REPO / image_path[len(IMAGE_ROOT) + 1:]


def _click_command(program: str) -> click.Command:
    """The click command behind a console script of this environment."""
    assert (BIN / program).is_file(), f"{program} is not installed in {BIN}"
    if program == "dask":
        import dask.cli

        for ep in importlib.metadata.entry_points(group="dask_cli"):
            if ep.name not in dask.cli.cli.commands:
                dask.cli._register_command_ep(dask.cli.cli, ep)
        return dask.cli.cli
    module = {"dagster": "dagster._cli", "dagster-webserver": "dagster_webserver.cli",
              "dagster-daemon": "dagster._daemon.cli"}[program]
    return importlib.import_module(module).cli


def _parse(argv: list[str]) -> tuple[click.Command, dict]:
    """Parse a command line with the program's own click definition (unknown options fail), paths in the
    image mapped to the repository (click checks that they exist)."""
    argv = [str(_in_repo(a)) if a.startswith(IMAGE_ROOT + "/") else a for a in argv]
    cmd = _click_command(argv[0])
    ctx = cmd.make_context(argv[0], argv[1:])
    while isinstance(cmd, click.Group):
        name, cmd, rest = cmd.resolve_command(ctx, [*ctx._protected_args, *ctx.args])
        ctx = cmd.make_context(name, rest, parent=ctx)
    return cmd, ctx.params


def _all_commands() -> dict[str, list[str]]:
    commands = {"Dockerfile CMD": _dockerfile_cmd()}
    for name, service in _built().items():
        commands[f"compose {name}"] = _command(service)
        test = (service.get("healthcheck") or {}).get("test")
        if test and test[0] == "CMD":
            commands[f"compose {name} healthcheck"] = test[1:]
    for deployment in HELM["dagster-user-deployments"]["deployments"]:
        port = str(deployment["port"])
        if "codeServerArgs" in deployment:
            argv = ["dagster", "code-server", "start", "-h", "0.0.0.0", "-p", port, *deployment["codeServerArgs"]]
        else:
            argv = ["dagster", "api", "grpc", "-h", "0.0.0.0", "-p", port, *deployment["dagsterApiGrpcArgs"]]
        commands[f"helm {deployment['name']}"] = argv
    return commands


def _walk(node: object, path: str = ""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield f"{path}.{k}", k, v
            yield from _walk(v, f"{path}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, f"{path}[{i}]")


@pytest.fixture
def location_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "store").mkdir()
    (tmp_path / "data").mkdir()
    monkeypatch.setenv("HOWTO3D_STORE", str(tmp_path / "store"))
    monkeypatch.setenv("HOWTO3D_DATA", str(tmp_path / "data"))


# --- images and the Dockerfile -----------------------------------------------------------------------------

def test_images_are_built_from_the_repository_dockerfile() -> None:
    assert {"code-location", "webserver", "daemon"} <= set(_built())
    tags = set()
    for name, service in _services().items():
        if "build" not in service:
            assert str(service.get("image", "")).startswith(EXTERNAL_IMAGES), f"{name}: image {service.get('image')}"
            continue
        build = service["build"]
        context = (DEPLOY / build["context"]).resolve()
        assert context == REPO, f"{name}: build context {context}"
        assert (context / build.get("dockerfile", "Dockerfile")).resolve() == REPO / "Dockerfile"
        tags.add(service["image"])
    assert len(tags) == 1, f"one image for every built service, got {tags}"
    helm_images = {(c["image"]["repository"], str(c["image"]["tag"])) for c in
                   [*HELM["dagster-user-deployments"]["deployments"], HELM["dagsterWebserver"], HELM["dagsterDaemon"]]}
    assert len(helm_images) == 1, f"one image for the user code, the webserver and the daemon, got {helm_images}"


def test_dockerfile_copies_what_exists_and_installs_the_k8s_extra() -> None:
    copies = [line.split()[1:] for line in DOCKERFILE.splitlines() if line.startswith("COPY ")]
    assert copies
    copied = set()
    for *sources, _dest in copies:
        for source in sources:
            assert (REPO / source).exists(), f"COPY {source}: not in the repository"
            copied.add(source.rstrip("/"))
    assert "deploy" in copied  # the instance template and the gRPC workspace the commands name
    assert '".[k8s]"' in DOCKERFILE or "'.[k8s]'" in DOCKERFILE or " .[k8s]" in DOCKERFILE
    pyproject = (REPO / "pyproject.toml").read_text()
    assert re.search(r'^k8s = \["dagster-k8s==[0-9.]+"\]', pyproject, re.M)
    # every module a command loads is copied into the image
    for label, argv in _all_commands().items():
        if "-m" in argv:
            top = argv[argv.index("-m") + 1].split(".")[0]
            assert top in copied, f"{label}: package {top} is not copied into the image"
    for line in DOCKERFILE.splitlines():
        if line.startswith(("ENV ", "ARG ")):
            assert not re.search(r"PASSWORD|SECRET|TOKEN", line, re.I), f"a secret in the image: {line}"


def test_dockerfile_default_command_is_the_code_server() -> None:
    cmd, params = _parse(_dockerfile_cmd())
    assert cmd.name == "start" and params["module_name"] == "assets.location"
    assert params["host"] == "0.0.0.0" and params["port"] == 4000
    assert "EXPOSE 4000" in DOCKERFILE


# --- commands and modules ----------------------------------------------------------------------------------

def test_every_command_parses_with_the_installed_programs() -> None:
    commands = _all_commands()
    assert {"compose webserver", "compose daemon", "compose code-location", "helm howto3d"} <= set(commands)
    for label, argv in commands.items():
        assert argv[0] in ("dagster", "dagster-webserver", "dagster-daemon", "dask"), f"{label}: {argv[0]}"
        try:
            _parse(argv)
        except click.ClickException as exc:
            pytest.fail(f"{label}: {shlex.join(argv)}: {exc.format_message()}")
    for name, service in _services().items():
        if "build" not in service:
            assert "command" not in service, f"{name}: an external image keeps its own command"


def test_every_module_named_imports_and_has_defs(location_env: None) -> None:
    modules = {argv[argv.index("-m") + 1] for argv in _all_commands().values() if "-m" in argv}
    assert modules == {"assets.location"}
    for module in modules:
        defs = importlib.import_module(module).defs
        assert isinstance(defs, Definitions)
    workspace = yaml.safe_load((REPO / "workspace.yaml").read_text())  # the dev workspace names the same module
    assert workspace["load_from"][0]["python_module"]["module_name"] in modules


def test_the_code_location_loads_without_the_model_libraries(location_env: None) -> None:
    """The code server, every run's process and a `howto3d run` with nothing to do load the asset graph; the
    model libraries (torch alone about 1.3 s) and the graph and geometry ones (networkx, scipy: 0.45 s) are
    imported by the steps that use them."""
    probe = ("import sys, assets.location, howto3d.runner, howto3d.cli; "
             "print(' '.join(m for m in ('torch', 'transformers', 'mediapipe', 'matplotlib', 'networkx', 'scipy') "
             "if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120,
                          check=True)
    assert done.stdout.strip() == "", f"imported with the asset graph: {done.stdout.strip()}"


def test_grpc_workspace_points_at_the_code_server() -> None:
    workspace = yaml.safe_load((DEPLOY / "workspace.yaml").read_text())
    (entry,) = workspace["load_from"]
    server = entry["grpc_server"]
    assert server["location_name"] == "howto3d"
    assert server["host"] in _services(), f"{server['host']} is no compose service"
    _, params = _parse(_command(_services()[server["host"]]))
    assert params["port"] == server["port"]
    for name in ("webserver", "daemon"):
        argv = _command(_services()[name])
        target = argv[argv.index("-w") + 1]
        assert _in_repo(target) == DEPLOY / "workspace.yaml"
        assert ("./workspace.yaml", target) in _mounts(_services()[name])


# --- variables ---------------------------------------------------------------------------------------------

def test_howto3d_variables_are_settings() -> None:
    valid = {f"HOWTO3D_{f.name.upper()}" for f in fields(Settings) if f.name not in ("data_root", "store_root")}
    valid |= {"HOWTO3D_DATA", "HOWTO3D_STORE"}
    named = {path.name: set(re.findall(r"\bHOWTO3D_[A-Z0-9_]*[A-Z0-9]", path.read_text())) for path in TEXT_FILES}
    for name, variables in named.items():
        assert variables <= valid, f"{name}: not settings: {sorted(variables - valid)}"
    for name in ("docker-compose.yml", "helm-values.yaml", "Dockerfile"):
        assert {"HOWTO3D_STORE", "HOWTO3D_DATA"} <= named[name], name


def test_compose_settings_are_valid(tmp_path: Path) -> None:
    for name, service in _built().items():
        env = {k: _interpolate(v) for k, v in _env(service).items()}
        assert env["HOWTO3D_STORE"] in [t for _, t in _mounts(service)], f"{name}: the store is not a volume"
        assert env["HOWTO3D_DATA"] in [t for _, t in _mounts(service)], f"{name}: the data root is not a volume"
        settings = resolve_settings(tmp_path, environ=env)  # raises on a bad value
        assert settings.data_root == env["HOWTO3D_DATA"] and settings.dagster_storage == "postgres"
        dask = resolve_settings(tmp_path, environ={**env, "HOWTO3D_EXECUTOR": "dask",
                                                   "HOWTO3D_DASK_SCHEDULER": "tcp://dask-scheduler:8786"})
        assert dask.executor == "dask"
    scheduler = _command(_services()["dask-scheduler"])
    worker = _command(_services()["dask-worker"])
    assert f"tcp://dask-scheduler:{scheduler[scheduler.index('--port') + 1]}" in worker
    assert worker[worker.index("--nthreads") + 1] == "1"  # Dagster is not thread-safe
    # the preload the local cluster uses, a module of this repository with Dask's hook
    assert worker[worker.index("--preload") + 1] == WORKER_PRELOAD
    assert callable(importlib.import_module(WORKER_PRELOAD).dask_setup)


def test_postgres_variables_are_the_runner_ones() -> None:
    valid = set(POSTGRES_ENV.values())
    for path in TEXT_FILES:
        named = set(re.findall(r"\bDAGSTER_PG_[A-Z0-9_]*[A-Z0-9]", path.read_text()))
        assert named <= valid, f"{path.name}: unknown {sorted(named - valid)}"
    postgres = _services()["postgres"]
    for name, service in _built().items():
        env = _env(service)
        assert valid <= set(env), f"{name}: missing {sorted(valid - set(env))}"
        assert env["DAGSTER_PG_HOST"] == "postgres" and "postgres" in _services()
        for field, pg_var in (("PASSWORD", "DAGSTER_PG_PASSWORD"), ("USER", "DAGSTER_PG_USERNAME"),
                              ("DB", "DAGSTER_PG_DB")):
            assert _env(postgres)[f"POSTGRES_{field}"] == env[pg_var], f"{name}: {pg_var} is not the server's"
        assert any(t == f"{env['DAGSTER_HOME']}/dagster.yaml" and s == "./dagster.yaml" for s, t in _mounts(service))


# --- exposure and secrets ----------------------------------------------------------------------------------

def test_only_the_authenticating_proxy_publishes_a_port() -> None:
    publishing = {name for name, service in _services().items() if service.get("ports")}
    assert publishing == {"proxy"}
    proxy = _services()["proxy"]
    assert proxy["image"].startswith("nginx:")
    conf = (DEPLOY / "nginx.conf").read_text()
    assert re.search(r"^\s*auth_basic\s+\"[^\"]+\";", conf, re.M), "no basic auth"
    (user_file,) = re.findall(r"auth_basic_user_file\s+(\S+);", conf)
    mounts = dict((t, s) for s, t in _mounts(proxy))
    assert mounts.get("/etc/nginx/conf.d/default.conf") == "./nginx.conf"
    assert user_file in mounts, "the password file is not mounted"
    (upstream,) = re.findall(r"proxy_pass\s+http://([^;/]+);", conf)
    host, port = upstream.split(":")
    _, params = _parse(_command(_services()[host]))
    assert host == "webserver" and params["port"] == int(port)
    helm_ui = HELM["dagsterWebserver"]["service"]
    assert helm_ui["type"] == "ClusterIP" and HELM["ingress"]["enabled"] is False


def test_no_password_is_written_into_any_file() -> None:
    interpolation = re.compile(r"\$\{[A-Z0-9_]+(:\?[^}]*)?\}")  # no `:-default`: a default would be a literal
    for doc_name, doc in (("docker-compose.yml", COMPOSE), ("helm-values.yaml", HELM)):
        for path, key, value in _walk(doc):
            if "password" in str(key).lower() and not isinstance(value, bool):
                assert isinstance(value, str) and interpolation.fullmatch(value), f"{doc_name}{path}: {value!r}"
            if isinstance(value, list):  # Kubernetes env lists: a password only by valueFrom
                for item in value:
                    if isinstance(item, dict) and "password" in str(item.get("name", "")).lower():
                        assert "value" not in item, f"{doc_name}{path}: {item}"
    assert not any("postgresqlPassword" in str(k) for _, k, _ in _walk(HELM))
    assert HELM["generatePostgresqlPasswordSecret"] is False and HELM["global"]["postgresqlSecretName"]
    env_vars = HELM["runLauncher"]["config"]["k8sRunLauncher"]["envVars"]
    assert not any("PASSWORD" in v for v in env_vars)
    db = yaml.safe_load((DEPLOY / "dagster.yaml").read_text())["storage"]["postgres"]["postgres_db"]
    assert {k: v["env"] for k, v in db.items() if k != "scheme"} == POSTGRES_ENV
    # the user's password file stays out of git and out of the image's build context
    assert "deploy/htpasswd" in (REPO / ".gitignore").read_text().split()
    assert "deploy/htpasswd" in (REPO / ".dockerignore").read_text().split()


def test_files_mounted_from_the_repository_exist() -> None:
    user_made = set()
    for name, service in _services().items():
        for volume in service.get("volumes", []):
            source = volume if isinstance(volume, str) else volume["source"]
            source = source.split(":")[0]
            if not source.startswith("."):
                assert source in COMPOSE["volumes"], f"{name}: volume {source} is not declared"
                continue
            if not (DEPLOY / source).exists():
                # made by the user: compose must refuse to start without it (not create a folder)
                assert isinstance(volume, dict) and volume["bind"]["create_host_path"] is False, f"{name}: {source}"
                user_made.add(source)
    assert user_made == {"./htpasswd"}


# --- the Dagster instance ----------------------------------------------------------------------------------

def test_instance_config_is_valid_dagster_config(monkeypatch: pytest.MonkeyPatch) -> None:
    for var, value in PG_DUMMY.items():
        monkeypatch.setenv(var, value)
    ref = InstanceRef.from_dir(str(DEPLOY))  # validates the whole file against Dagster's instance schema
    storage = ref.storage_data
    assert (storage.module_name, storage.class_name) == ("dagster_postgres", "DagsterPostgresStorage")
    from dagster_postgres import DagsterPostgresStorage
    from dagster_postgres.utils import pg_url_from_config

    result = process_config(DagsterPostgresStorage.config_type(), yaml.safe_load(storage.config_yaml))
    assert result.success, result.errors
    assert pg_url_from_config(result.value) == "postgresql+psycopg2://someone:not-a-secret@db.invalid:6543/somedb"
    monkeypatch.delenv("DAGSTER_PG_PASSWORD")  # the password really is read from the environment
    assert not process_config(DagsterPostgresStorage.config_type(), yaml.safe_load(storage.config_yaml)).success

    assert type(ref.run_launcher).__name__ == "DefaultRunLauncher"
    coordinator = ref.run_coordinator
    assert type(coordinator).__name__ == "QueuedRunCoordinator"
    queue = ConcurrencyConfig.from_concurrency_settings(ref.settings["concurrency"],
                                                        coordinator.get_run_queue_config()).run_queue_config
    assert queue.tag_concurrency_limits == STAGE_LIMITS
    assert queue.max_concurrent_runs >= 1
    assert ref.settings["telemetry"] == {"enabled": False}
    assert ref.settings["run_monitoring"]["enabled"] is True


# --- Kubernetes --------------------------------------------------------------------------------------------

def test_helm_values_share_the_store_with_every_run_pod() -> None:
    (deployment,) = HELM["dagster-user-deployments"]["deployments"]
    assert HELM["dagster-user-deployments"]["enabled"] is True
    args = deployment.get("codeServerArgs") or deployment["dagsterApiGrpcArgs"]
    assert args == ["-m", "assets.location"] and deployment["port"] == 4000
    env = {e["name"]: e["value"] for e in deployment["env"]}
    mounts = {m["mountPath"]: m for m in deployment["volumeMounts"]}
    assert env["HOWTO3D_STORE"] in mounts and env["HOWTO3D_DATA"] in mounts
    claims = {v["name"]: v["persistentVolumeClaim"]["claimName"] for v in deployment["volumes"]}
    assert {m["name"] for m in mounts.values()} <= set(claims)
    launcher = HELM["runLauncher"]
    assert launcher["type"] == "K8sRunLauncher"
    k8s = launcher["config"]["k8sRunLauncher"]
    assert k8s["volumes"] == deployment["volumes"] and k8s["volumeMounts"] == deployment["volumeMounts"]
    assert sorted(k8s["envVars"]) == sorted(f"{k}={v}" for k, v in env.items())
    assert deployment["includeConfigInLaunchedRuns"]["enabled"] is True
    assert HELM["postgresql"]["postgresqlScheme"] == "postgresql+psycopg2"


def test_helm_run_queue_has_the_stage_limits() -> None:
    coordinator = HELM["dagsterDaemon"]["runCoordinator"]
    assert coordinator["enabled"] is True and coordinator["type"] == "QueuedRunCoordinator"
    queued = coordinator["config"]["queuedRunCoordinator"]
    assert queued["tagConcurrencyLimits"] == STAGE_LIMITS and queued["maxConcurrentRuns"] >= 1
    assert HELM["dagsterDaemon"]["runMonitoring"]["enabled"] is True
    assert HELM["telemetry"]["enabled"] is False
