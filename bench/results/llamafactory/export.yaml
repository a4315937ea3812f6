model_name_or_path: <repo>/runs/llamafactory/base
adapter_name_or_path: <repo>/runs/llamafactory/lora
template: alpaca
finetuning_type: lora
export_dir: <repo>/runs/llamafactory/merged
export_device: cpu
export_legacy_format: false
