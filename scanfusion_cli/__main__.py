from scanfusion_cli.cli import main

main()
