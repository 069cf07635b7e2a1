# dynmarker with Docker Compose.
#
#   docker compose up                      # simulated landing + headless display agent
#   open http://localhost:8080/            # operator page;  /display on a tablet
#   docker compose --profile camera up station-camera    # a real camera instead
#
# Configuration: environment variables (below, with their defaults; put them in
# a .env file next to this one) and the CLI options in each `command`. Every
# command here is checked by tests/test_compose.py against the real parsers.

name: dynmarker

x-dynmarker: &dynmarker
  build: .
  image: dynmarker:local
  restart: "no"
  volumes:
    - ./runs:/runs

services:
  # The ground station running the simulator with the web display: the headless
  # agent below (or a tablet opening http://<this machine>:8080/display) is its screen.
  station:
    <<: *dynmarker
    command:
      - dynmarker-station
      - sim
      - --display
      - web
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

  # The headless display agent: a screen for the station without a tablet.
  display:
    <<: *dynmarker
    command:
      - dynmarker-display
      - --url
      - ws://station:8080/display
      - --refresh-hz
      - "60"
    depends_on:
      station:
        condition: service_healthy
    healthcheck:
      # Healthy while it can reach its station.
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://station:8080/', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 3

  # The station on a real camera: `docker compose --profile camera up station-camera`.
  # Put the calibration at ./config/camera.yaml; pass the camera device through.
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
      - --vehicle
      - "${DYNMARKER_VEHICLE:-none}"
      - --autopilot
      - "${DYNMARKER_AUTOPILOT:-ardupilot}"
      - --video-latency-ms
      - "${DYNMARKER_VIDEO_LATENCY_MS:-80}"
      - --record
      - /runs/camera-{t}
    environment:
      DYNMARKER_PORT: "8080"
    devices:
      - "${DYNMARKER_CAMERA_DEVICE:-/dev/video0}:/dev/video0"
    volumes:
      - ./runs:/runs
      - ./config:/config:ro
    ports:
      - "${DYNMARKER_PORT:-8080}:8080"
      # MAVLink from the autopilot / a telemetry radio bridge, when --vehicle mavlink:udpin:0.0.0.0:14550
      - "${DYNMARKER_MAVLINK_PORT:-14550}:14550/udp"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 10s
