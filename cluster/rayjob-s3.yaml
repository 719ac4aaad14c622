# A KubeRay RayJob with its sweeps in an S3 bucket (AWS, MinIO, ...): no shared volume.
# The driver and every worker read the bucket's credentials from the secret aesweep-s3,
# as environment variables only (aesweep writes them nowhere):
#   kubectl create secret generic aesweep-ray-token --from-literal=token=$(openssl rand -hex 16)
#   kubectl create secret generic aesweep-s3 \
#     --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=... \
#     --from-literal=AWS_DEFAULT_REGION=eu-west-1
#     # for MinIO or another S3-compatible server, also: --from-literal=AWS_ENDPOINT_URL=http://minio:9000
#   kubectl apply -f cluster/rayjob-s3.yaml ; kubectl logs -f job/aesweep-optuna-s3
# Afterwards, from anywhere with the same credentials in the environment:
#   aesweep status s3://my-aesweep-bucket/results/optuna
#   aesweep export s3://my-aesweep-bucket/results/optuna --out best.yaml
# On EKS an IAM role for the service account (IRSA) can replace the keys: pyarrow's
# default credential chain picks it up; keep AWS_DEFAULT_REGION.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: aesweep-optuna-s3
spec:
  entrypoint: >-
    aesweep run search_spaces/optuna.yaml --storage-path s3://my-aesweep-bucket/results
    --address auto
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.60.0"
    headGroupSpec:
      rayStartParams: {dashboard-host: "127.0.0.1", num-cpus: "0"}
      template:
        spec:
          containers:
            - name: ray-head
              image: ghcr.io/example/aesweep:0.1.0
              workingDir: /home/ray/aesweep
              env:
                - {name: RAY_AUTH_MODE, value: token}
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: aesweep-ray-token, key: token}}
              envFrom:
                - secretRef: {name: aesweep-s3}
    workerGroupSpecs:
      - groupName: cpu
        replicas: 8
        rayStartParams: {num-cpus: "2"}
        template:
          spec:
            containers:
              - name: ray-worker
                image: ghcr.io/example/aesweep:0.1.0
                env:
                  - {name: RAY_AUTH_MODE, value: token}
                  - name: RAY_AUTH_TOKEN
                    valueFrom: {secretKeyRef: {name: aesweep-ray-token, key: token}}
                envFrom:
                  - secretRef: {name: aesweep-s3}
                resources: {requests: {cpu: "2", memory: 4Gi}}
