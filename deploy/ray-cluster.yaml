# An on-premise Ray cluster for ccalib (`ray up deploy/ray-cluster.yaml`), every node running
# the image built from the repository's Dockerfile:
#   docker build -t ccalib:latest . && docker push <registry>/ccalib:latest
# Fill in the hosts; the head node runs the driver (`ccalib run` via `ccalib submit`), the
# results database is a PostgreSQL server, and MLflow a tracking server (see README).
cluster_name: ccalib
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
min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 30
head_start_ray_commands:
  - ray stop
  - >-
    ray start --head --port=6379 --dashboard-host=0.0.0.0
    --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379
