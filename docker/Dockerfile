# The SDM workstation. Build from the repository root:
#   docker build -f docker/Dockerfile -t sdm-workstation .
# The install step is the README's run command, unchanged (tests/test_docker.py checks it).
FROM python:3.11-slim
WORKDIR /opt/workstation
COPY . .
RUN python -m pip install -e .
EXPOSE 8080 8000
# The servers bind the container's loopback unless told: a published port then reaches nothing.
# To serve through a published port, pass the addresses as the command's arguments, as
# compose.yaml does (and publish on the host's loopback only):
#   docker run -p 127.0.0.1:8080:8080 -p 127.0.0.1:8000:8000 sdm-workstation \
#     workstation serve --host 0.0.0.0 --api-host 0.0.0.0
# The token: $WORKSTATION_TOKEN, else the file the first start writes in the container (the log
# says where; it never prints the token without a terminal).
CMD ["workstation", "serve"]
