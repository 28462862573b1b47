# swarmplan in containers: the control center (api) and the MAVLink emulator (emulator) talk
# MAVLink 2 over UDP on the compose network; the database lives on the swarmplan-data volume.
#
#   docker compose up --build            # dashboard on http://localhost:8000/
#   docker compose --profile sitl up     # also a PX4 SITL vehicle (instead of, or beside, the emulator)
#
# Settings: SWARMPLAN_* variables (see .env.example); put them in .env. Without
# SWARMPLAN_API_KEYS the api generates a key at start and prints it in its log.
name: swarmplan

x-image: &image
  build:
    context: .
    dockerfile: Dockerfile
  image: swarmplan:latest

services:
  api:
    <<: *image
    command: ["swarmplan", "serve", "--host", "0.0.0.0", "--port", "8000", "--mavlink-url", "udpin://0.0.0.0:14550"]
    env_file:
      - path: .env
        required: false
    environment:
      SWARMPLAN_DATABASE_URL: sqlite:////data/swarmplan.db
      SWARMPLAN_API_KEYS: ${SWARMPLAN_API_KEYS:-}
      SWARMPLAN_HOME_LAT: "25.3"
      SWARMPLAN_HOME_LON: "51.5"
    ports:
      - "8000:8000"
    expose:
      - "14550/udp"
    volumes:
      - swarmplan-data:/data
    networks:
      mavlink:
        ipv4_address: 172.28.0.10  # fixed: PX4's mavlink module wants the ground station's IP
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2).status != 200)"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3
    restart: unless-stopped

  emulator:
    <<: *image
    # vehicle i (sysid i) listens on 14540+i-1 and sends to the ground station api:14550
    command: ["swarmplan", "emulate", "--vehicles", "4", "--base-port", "14540", "--gcs-host", "api",
              "--gcs-port", "14550", "--bind-host", "0.0.0.0", "--home", "25.3,51.5", "--speedup", "1"]
    expose:
      - "14540-14543/udp"
    networks: [mavlink]
    depends_on:
      api:
        condition: service_started
    restart: unless-stopped

  px4-sitl:
    # optional: one PX4 SITL quadrotor (Gazebo, headless); its argument is the IP it sends
    # MAVLink to (the api container, UDP 14550)
    profiles: ["sitl"]
    image: jonasvautherin/px4-gazebo-headless:1.14.3
    command: ["172.28.0.10"]
    environment:
      PX4_HOME_LAT: "25.3"
      PX4_HOME_LON: "51.5"
      PX4_HOME_ALT: "0"
    expose:
      - "14540/udp"
    networks: [mavlink]
    depends_on:
      api:
        condition: service_started

networks:
  mavlink:
    ipam:
      config:
        - subnet: 172.28.0.0/24

volumes:
  swarmplan-data:
