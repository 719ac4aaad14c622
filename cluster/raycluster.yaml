# A KubeRay RayCluster: one head, autoscaled CPU workers, all running the aesweep image.
# kubectl apply -f cluster/raycluster.yaml
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: aesweep
spec:
  rayVersion: "2.60.0"
  headGroupSpec:
    rayStartParams:
      dashboard-host: "127.0.0.1"   # reach it with kubectl port-forward, never a LoadBalancer
      num-cpus: "0"                 # the head runs the driver, trials go to workers
    template:
      spec:
        containers:
          - name: ray-head
            image: ghcr.io/example/aesweep:0.1.0   # built from cluster/Dockerfile
            env:
              - {name: RAY_AUTH_MODE, value: token}
              - name: RAY_AUTH_TOKEN
                valueFrom: {secretKeyRef: {name: aesweep-ray-token, key: token}}
            resources:
              requests: {cpu: "2", memory: 8Gi}
            volumeMounts:
              - {name: results, mountPath: /mnt/aesweep}
        volumes:
          - name: results
            persistentVolumeClaim: {claimName: aesweep-results}   # ReadWriteMany (NFS)
  workerGroupSpecs:
    - groupName: cpu
      replicas: 4
      minReplicas: 1
      maxReplicas: 16
      rayStartParams: {num-cpus: "4"}
      template:
        spec:
          containers:
            - name: ray-worker
              image: ghcr.io/example/aesweep:0.1.0
              env:
                - {name: RAY_AUTH_MODE, value: token}
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: aesweep-ray-token, key: token}}
              resources:
                requests: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - {name: results, mountPath: /mnt/aesweep}
          volumes:
            - name: results
              persistentVolumeClaim: {claimName: aesweep-results}
