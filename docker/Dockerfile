# The SDM workstation. Build from the repository root:
#   docker build -f docker/Dockerfile -t sdm-workstation .
# The install step is the README's run command, unchanged (tests/test_docker.py checks it).
FROM python:3.11-slim
WORKDIR /opt/workstation
COPY . .
RUN python -m pip install -e .
EXPOSE 8080 8000
# Inside the container the servers listen on all interfaces; compose publishes them on the
# host's loopback only.
CMD ["workstation", "serve", "--host", "0.0.0.0", "--api-host", "0.0.0.0"]
