# icpg: the reference-trajectory service (REST + websocket API on 8000, therapist console on 8080).
#
#   docker build -t icpg .                                   # dependencies from the package index
#   docker run --rm -p 8000:8000 -p 8080:8080 -v icpg-data:/home/icpg/data icpg
#
# Air-gapped: on a machine with internet, fetch the wheels and .debs once, inside the base image
# so the .debs match its Debian release, then carry the folder to the build host:
#   docker run --rm -v "$PWD":/src -w /src python:3.11-slim \
#     sh -c 'apt-get update -qq && python3 scripts/build_wheelhouse.py --debs wheelhouse'
#   docker build --build-arg WHEELHOUSE=wheelhouse -t icpg .   # needs no network at all
#
# WHEELHOUSE names a folder inside the build context; when it is set, pip installs from that
# folder only (--no-index). The build context is bind-mounted for the one install step instead of
# copied, so neither the sources nor the wheelhouse end up in a layer. Needs BuildKit (docker 23+,
# the default builder) or podman/buildah; with podman use `--format docker` to keep HEALTHCHECK.
FROM python:3.11-slim

ARG WHEELHOUSE=
# The one system library a wheel does not bundle: Pinocchio's OpenMP runtime (libgomp.so.1).
# Air-gapped, it comes as a .deb from WHEELHOUSE/debs (scripts/build_wheelhouse.py --debs),
# made for the base image's Debian release; otherwise from the Debian mirror.
ARG SYSTEM_PACKAGES="libgomp1"
RUN --mount=type=bind,target=/context \
    set -eu; \
    debs="/context/$WHEELHOUSE/debs"; \
    . /etc/os-release; \
    if [ -n "$WHEELHOUSE" ] && [ -d "$debs" ]; then \
      if [ "$(cat "$debs/RELEASE")" != "$VERSION_CODENAME" ]; then \
        echo "$debs holds .debs for Debian $(cat "$debs/RELEASE"), the base image is $VERSION_CODENAME:" \
             "rerun scripts/build_wheelhouse.py --debs on a $VERSION_CODENAME machine" >&2; exit 1; \
      fi; \
      dpkg -i "$debs"/*.deb; \
    elif [ -n "$WHEELHOUSE" ]; then \
      echo "WHEELHOUSE=$WHEELHOUSE has no debs/ folder for $SYSTEM_PACKAGES; make it with" \
           "scripts/build_wheelhouse.py --debs (on a Debian $VERSION_CODENAME machine)" >&2; exit 1; \
    else \
      apt-get update; \
      apt-get install -y --no-install-recommends $SYSTEM_PACKAGES; \
      rm -rf /var/lib/apt/lists/*; \
    fi; \
    useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin icpg; \
    install -d -o icpg -g icpg /home/icpg/data
# Install the package and its dependencies into /opt/icpg: a plain `pip install .`, as on any
# machine. The sources are copied out of the read-only context (pip builds in the source tree).
# The C++ headers that Pinocchio's wheels ship for compiling against them (~200 MB) are removed:
# nothing compiles C++ at run time.
RUN --mount=type=bind,target=/context \
    set -eu; \
    export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1; \
    if [ -n "$WHEELHOUSE" ]; then \
      test -d "/context/$WHEELHOUSE" || { echo "WHEELHOUSE=$WHEELHOUSE is not a folder in the build context" >&2; exit 1; }; \
      export PIP_NO_INDEX=1 PIP_FIND_LINKS="/context/$WHEELHOUSE"; \
    fi; \
    mkdir /tmp/src; \
    (cd /context && tar -c --exclude="./${WHEELHOUSE:-wheelhouse}" .) | tar -x -C /tmp/src; \
    python3 -m venv /opt/icpg; \
    /opt/icpg/bin/pip install --quiet /tmp/src; \
    rm -rf /tmp/src /opt/icpg/lib/python3.11/site-packages/cmeel.prefix/include; \
    /opt/icpg/bin/python -c "import cpg, motions.robots, server.app, web.console, web.robot_view"; \
    /opt/icpg/bin/icpg --help >/dev/null

# numba's cache, compiled now so a new container runs the compiled kernel at once (otherwise
# every new container compiles the CPG kernel in the background first, about 20 s): `icpg
# warm-up` compiles it; then the service itself is started once, on loopback, and stopped as
# soon as /api/health says its loop runs. NUMBA_CPU_NAME=generic (here and at run time) makes
# the cache valid on any x86-64 CPU, not only the build machine's; the files go to
# NUMBA_CACHE_DIR.
ENV NUMBA_CACHE_DIR=/home/icpg/.cache/numba \
    NUMBA_CPU_NAME=generic \
    MPLCONFIGDIR=/home/icpg/.cache/matplotlib
RUN set -eu; \
    /opt/icpg/bin/icpg warm-up; \
    warm=$(mktemp -d); \
    /opt/icpg/bin/icpg serve --host 127.0.0.1 --port 18765 --no-console \
      --history "$warm/history.sqlite3" > "$warm/serve.log" 2>&1 & pid=$!; \
    ok=; for i in $(seq 1 600); do \
      if /opt/icpg/bin/python -c "import json, sys, urllib.request; h = json.load(urllib.request.urlopen('http://127.0.0.1:18765/api/health', timeout=2)); sys.exit(0 if h.get('loop_alive') else 1)" 2>/dev/null; then ok=1; break; fi; \
      kill -0 $pid 2>/dev/null || break; sleep 0.5; \
    done; \
    kill -TERM $pid 2>/dev/null || true; wait $pid || true; \
    if [ -z "$ok" ]; then echo "the warm-up service never became healthy:" >&2; cat "$warm/serve.log" >&2; exit 1; fi; \
    rm -rf "$warm"; \
    test -n "$(find "$NUMBA_CACHE_DIR" -name '*.nbi' | head -1)" || { echo "no numba cache in $NUMBA_CACHE_DIR" >&2; exit 1; }; \
    chown -R icpg:icpg /home/icpg/.cache

ENV PATH=/opt/icpg/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    ICPG_HISTORY_PATH=/home/icpg/data/icpg-history.sqlite3
USER icpg
WORKDIR /home/icpg
EXPOSE 8000 8080
# python:3.11-slim has no curl; the check is a few lines of the image's own Python, on the API
# port the service was given (ICPG_PORT, default 8000).
HEALTHCHECK --interval=30s --timeout=5s --start-period=15s --retries=3 \
  CMD ["python3", "-c", "import os, sys, urllib.request; url = 'http://127.0.0.1:%s/api/health' % os.environ.get('ICPG_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(url, timeout=4).status == 200 else 1)"]
# Both the API and the console listen on every interface of the container (loopback inside a
# container is unreachable through `-p`); set ICPG_TOKEN, which both then ask for.
CMD ["icpg", "serve", "--host", "0.0.0.0", "--console-host", "0.0.0.0"]
