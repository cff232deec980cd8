# Paint an asset library as a Kubernetes Indexed Job: pod k gets JOB_COMPLETION_INDEX=k and
# takes shard k of `completions` (passed as --shards). The manifest and the output live on a
# shared volume; re-applying the Job resumes where it stopped.
#
#   kubectl apply -f deploy/k8s-indexed-job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: matany-paint
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimit: 32
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: matany
          image: registry.example.com/matany:latest   # an image with the matany binary
          command: ["matany", "batch", "/data/library.jsonl", "-o", "/data/painted",
                    "--shards", "16", "--jobs", "2", "--timeout-s", "1800", "--max-memory-mib", "14000",
                    "--", "--views", "10", "--uv-size", "2048"]
          env:
            - name: RAYON_NUM_THREADS
              value: "8"
          resources:
            requests: { cpu: "8", memory: 16Gi }
            limits: { memory: 16Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: matany-data
