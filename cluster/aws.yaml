# Ray cluster launcher on AWS: `ray up cluster/aws.yaml`, then
#   ray attach cluster/aws.yaml
#   aesweep run search_spaces/optuna.yaml --address auto --storage-path /mnt/efs/aesweep
# (an EFS/NFS mount on every node: aesweep reads and writes its folders as files)
cluster_name: aesweep
max_workers: 8
upscaling_speed: 1.0
provider:
  type: aws
  region: eu-west-1
  cache_stopped_nodes: false
auth:
  ssh_user: ubuntu
docker:
  image: ghcr.io/example/aesweep:0.1.0   # built from cluster/Dockerfile
  container_name: ray_container
available_node_types:
  head:
    resources: {CPU: 0}          # the driver only; trials run on workers
    node_config: {InstanceType: m7i.large}
  cpu_worker:
    min_workers: 1
    max_workers: 8
    resources: {CPU: 4}
    node_config: {InstanceType: c7i.xlarge}
head_node_type: head
head_start_ray_commands:
  - ray stop
  - >-
    RAY_AUTH_MODE=token ray start --head --port=6379 --dashboard-host=127.0.0.1
    --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - RAY_AUTH_MODE=token ray start --address=$RAY_HEAD_IP:6379
