# The workstation driving URSim (Universal Robots' simulator, UR5) and the cable-drive peer.
#   docker compose -f docker/compose.yaml up --build
# then open http://127.0.0.1:8080/?token=$WORKSTATION_TOKEN (the workstation; without the token the
# page is view only) and http://127.0.0.1:6080 (URSim's pendant: power on, release the brakes and
# enable remote control before enabling motion). Unset, the token is generated in the container:
#   docker compose -f docker/compose.yaml exec workstation cat /root/.config/sdm-workstation/token
# Every port is bound to the host's loopback. tests/test_docker.py checks that each `workstation`
# command below is a valid invocation of this checkout's CLI.
services:
  ursim:
    image: universalrobots/ursim_e-series
    environment:
      ROBOT_MODEL: UR5
    ports:
      - "127.0.0.1:6080:6080"  # noVNC web pendant
      - "127.0.0.1:29999:29999"  # dashboard server
      - "127.0.0.1:30001-30004:30001-30004"  # primary/secondary/real-time/RTDE

  cable:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["workstation", "peers", "cable", "--interface", "udp_multicast", "--channel", "239.74.163.2", "--node-id", "1"]

  workstation:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command:
      ["workstation", "serve", "--host", "0.0.0.0", "--api-host", "0.0.0.0", "--rate", "500",
       "--hardware", "docker/hardware-ursim.toml"]
    environment:
      WORKSTATION_TOKEN: ${WORKSTATION_TOKEN:-}  # empty: the token file in the container
    cap_add:
      - SYS_NICE  # SCHED_FIFO for the control loop, SCHED_RR 1 and nice -10 for the servers
    ports:
      - "127.0.0.1:8080:8080"
      - "127.0.0.1:8000:8000"
    depends_on:
      - ursim
      - cable
