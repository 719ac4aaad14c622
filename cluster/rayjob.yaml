# A KubeRay RayJob: a cluster for one sweep, torn down when `aesweep run` ends.
# kubectl apply -f cluster/rayjob.yaml ; kubectl logs -f job/aesweep-optuna
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: aesweep-optuna
spec:
  entrypoint: >-
    aesweep run search_spaces/optuna.yaml --storage-path /mnt/aesweep/results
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
              volumeMounts: [{name: results, mountPath: /mnt/aesweep}]
          volumes:
            - name: results
              persistentVolumeClaim: {claimName: aesweep-results}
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
                resources: {requests: {cpu: "2", memory: 4Gi}}
                volumeMounts: [{name: results, mountPath: /mnt/aesweep}]
            volumes:
              - name: results
                persistentVolumeClaim: {claimName: aesweep-results}
