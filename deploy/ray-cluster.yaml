# An on-premise Ray cluster for ccalib (`ray up deploy/ray-cluster.yaml`), every node running
# the image built from the repository's Dockerfile:
#   docker build -t ccalib:latest . && docker push <registry>/ccalib:latest
# Fill in the hosts; the head node runs the driver (`ccalib run` via `ccalib submit`), the
# results database is a PostgreSQL server, and MLflow a tracking server (see README).
#
# Every node runs with Ray's token authentication (RAY_AUTH_MODE=token): the GCS, the
# raylets, the dashboard and its Jobs API refuse any caller without the cluster's token.
# `ray up` ships the token of the machine it runs on (~/.ray/auth_token, or RAY_AUTH_TOKEN_PATH;
# made once with `ray get-auth-token --generate`, mode 0600) to the head node, and the head to
# the workers. Whoever submits (`ccalib submit`, `ray job ...`) needs that token in their own
# ~/.ray/auth_token (docs/security.md#ray-token-authentication).
cluster_name: ccalib
auth_mode: token
provider:
  type: local
  head_ip: HEAD_HOST
  worker_ips: [WORKER_HOST_1, WORKER_HOST_2]
auth:
  ssh_user: ubuntu
docker:
  image: REGISTRY/ccalib:latest
  container_name: ccalib
  pull_before_run: true
  run_options: ["--ulimit nofile=65536:65536", "--shm-size=4g"]
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 30
# the dashboard (and Jobs API, port 8265) on the head's own address, not on every interface
head_start_ray_commands:
  - ray stop
  - >-
    RAY_AUTH_MODE=token ray start --head --port=6379 --dashboard-host=HEAD_HOST
    --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - RAY_AUTH_MODE=token ray start --address=$RAY_HEAD_IP:6379
