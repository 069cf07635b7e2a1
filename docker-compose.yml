# dynmarker with Docker Compose.
#
#   docker compose up            # a simulated landing, its headless display agent inside
#                                # the station container; operator page: the
#                                # http://localhost:8080/?token=... it prints (`docker compose logs`)
#                                # run folders (logs, plots, recordings) land in ./runs
#   docker compose --profile camera up station-camera        # a real camera, tablet display
#   docker compose --profile camera up station-camera display  # ... or a headless stand-in
#
# Configuration: the environment variables below (defaults after ":-"; put your
# values in a .env file next to this one) and the CLI options of each command.
# tests/test_compose.py checks every command against the real parsers.

name: dynmarker

x-dynmarker: &dynmarker
  build: .
  image: dynmarker:local
  restart: "no"
  volumes:
    - ./runs:/app/runs

services:
  # The ground station flying the simulator in real time over real WebSockets,
  # with a real headless display agent (a subprocess in this container).
  station:
    <<: *dynmarker
    command:
      - dynmarker-station
      - sim
      - --mode
      - realtime
      - --display
      - headless
      - --host
      - 0.0.0.0
      - --port
      - "8080"
    environment:
      DYNMARKER_PORT: "8080"
    ports:
      - "${DYNMARKER_PORT:-8080}:8080"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 10s

  # The station on a real camera. Put the calibration at ./config/camera.yaml,
  # pass the camera device through, then open the display URL it prints
  # (`docker compose logs station-camera`, with its token) on the tablet.
  # Nothing is sent to a vehicle unless DYNMARKER_VEHICLE and --control say so.
  station-camera:
    <<: *dynmarker
    profiles: ["camera"]
    command:
      - dynmarker-station
      - run
      - --camera
      - "${DYNMARKER_CAMERA:-0}"
      - --calibration
      - /config/camera.yaml
      - --display
      - web
      - --host
      - 0.0.0.0
      - --port
      - "8080"
      - --token
      - "${DYNMARKER_TOKEN:-}"
      - --public-address
      - "${DYNMARKER_PUBLIC_HOST:-localhost}:${DYNMARKER_CAMERA_PORT:-8081}"
      - --vehicle
      - "${DYNMARKER_VEHICLE:-none}"
      - --autopilot
      - "${DYNMARKER_AUTOPILOT:-ardupilot}"
      - --video-latency-ms
      - "${DYNMARKER_VIDEO_LATENCY_MS:-auto}"
      - --record
      - "runs/camera-{t}"
    environment:
      DYNMARKER_PORT: "8080"
      # Names clients use for the station (the Host allow-list): the headless
      # `display` service below reaches it as station-camera.
      DYNMARKER_PUBLIC_HOSTS: "station-camera"
    devices:
      - "${DYNMARKER_CAMERA_DEVICE:-/dev/video0}:/dev/video0"
    volumes:
      - ./runs:/app/runs
      - ./config:/config:ro
    ports:
      - "${DYNMARKER_CAMERA_PORT:-8081}:8080"
      # MAVLink in, for DYNMARKER_VEHICLE=mavlink:udpin:0.0.0.0:14550
      - "${DYNMARKER_MAVLINK_PORT:-14550}:14550/udp"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 10s

  # A headless display agent standing in for the tablet of the camera station
  # (bench tests; --dump-dir keeps every frame it showed). It needs the same
  # DYNMARKER_TOKEN as the station: without one the station makes a random
  # token and refuses this agent, which is the safe default.
  display:
    <<: *dynmarker
    profiles: ["camera"]
    command:
      - dynmarker-display
      - --url
      - "ws://station-camera:8080/ws/display?token=${DYNMARKER_TOKEN:-}"
      - --screen
      - "${DYNMARKER_DISPLAY_SCREEN:-2048x1536}"
      - --ppmm
      - "${DYNMARKER_DISPLAY_PPMM:-10.4}"
      - --refresh-hz
      - "60"
      - --dump-dir
      - runs/display-frames
    depends_on:
      station-camera:
        condition: service_healthy
    healthcheck:
      # Healthy while it can reach its station.
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://station-camera:8080/', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 3
